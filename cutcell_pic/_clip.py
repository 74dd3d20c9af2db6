"""Numba kernels that clip a triangle surface into the cells of a Cartesian grid.

Every facet is split at the grid planes it spans (axis-aligned Sutherland–Hodgman: x slabs,
then y, then z).  A cut point is computed from the edge's endpoints in lexicographic order,
so two facets sharing an edge produce bitwise-identical points, and points are classified
against a plane with plain ``<=``/``>=``.  A polygon lying in a grid plane belongs to the cell
on its fluid side (opposite its normal), so walls on grid planes close the face between.

For each piece in cell c the kernel accumulates, exactly for planar polygons,

    S_d(c) = ∫ n_d dA,                M_d(c) = ∫ (x_d − x_lo,d(c)) n_d dA,
    N_d(c) = ∫ ½ (x_d − x_lo,d(c))² n_d dA,   the piece area and its first moment,

with n the facet normal pointing out of the fluid.  Pieces beyond the upper end of the grid
along axis d (but inside it along the other two) add their S_d to an overflow bin: the
suffix sums of S_d along d then give the fluid area on every d-face (divergence theorem).
"""

import numpy as np
from numba import njit

MAX_VERTS = 16  # a triangle clipped by six planes has at most 9 vertices


@njit(cache=True, inline="always")
def _cut_point(p, q, axis, plane, out):
    """Point where edge (p, q) crosses ``x_axis = plane``, from the canonically ordered edge."""
    swap = False
    for d in range(3):
        if p[d] != q[d]:
            swap = q[d] < p[d]
            break
    a = q if swap else p
    b = p if swap else q
    t = (plane - a[axis]) / (b[axis] - a[axis])
    for d in range(3):
        out[d] = a[d] + t * (b[d] - a[d])
    out[axis] = plane


@njit(cache=True)
def _split(poly, m, axis, plane, lower, upper):
    """Split polygon ``poly[:m]`` at ``x_axis = plane``; returns the vertex counts (lower, upper).

    Vertices on the plane go to both sides; edges crossing it are cut.
    """
    nl = 0
    nu = 0
    cut = np.empty(3)
    for v in range(m):
        p = poly[v]
        q = poly[(v + 1) % m]
        pv = p[axis]
        qv = q[axis]
        if pv <= plane:
            lower[nl, :] = p
            nl += 1
        if pv >= plane:
            upper[nu, :] = p
            nu += 1
        if (pv < plane and qv > plane) or (pv > plane and qv < plane):
            _cut_point(p, q, axis, plane, cut)
            lower[nl, :] = cut
            nl += 1
            upper[nu, :] = cut
            nu += 1
    return nl, nu


@njit(cache=True, inline="always")
def _slab_of(planes, v):
    """Slab index of coordinate v: -1 below the grid, n beyond it, else k with planes[k] <= v < planes[k+1]."""
    n = planes.shape[0] - 1
    if v < planes[0]:
        return -1
    if v >= planes[n]:
        return n
    return np.searchsorted(planes, v, side="right") - 1


@njit(cache=True, inline="always")
def _slab_range(poly, m, axis, planes, normal_d):
    """First and last slab a polygon covers with positive extent (flat polygons: their fluid side)."""
    n = planes.shape[0] - 1
    vmin = poly[0, axis]
    vmax = poly[0, axis]
    for v in range(1, m):
        vmin = min(vmin, poly[v, axis])
        vmax = max(vmax, poly[v, axis])
    first = _slab_of(planes, vmin)
    if vmin == vmax:
        # in a plane normal to this axis: a polygon on a grid plane belongs to its fluid side
        if first >= 0 and first <= n and planes[min(first, n)] == vmin and normal_d > 0:
            first -= 1
        return first, first
    last = _slab_of(planes, vmax)
    if last >= 0 and last <= n and planes[min(last, n)] == vmax:
        last -= 1  # touches plane `last` only at its upper end
    return first, last


@njit(cache=True)
def _accumulate_piece(poly, m, i, j, k, f, nrm, shape, planes_x, planes_y, planes_z,
                      s_face, moment, moment2, area, area_moment, rec_cell, rec_facet, rec_area, n_rec):
    """Add one clipped piece to the cell sums; returns the new record count (records may grow)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n_out = (i == nx) + (j == ny) + (k == nz)
    if n_out >= 2 or m < 3:
        return n_rec, rec_cell, rec_facet, rec_area
    # vector area by a fan from vertex 0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    lo0 = planes_x[min(i, nx)]
    lo1 = planes_y[min(j, ny)]
    lo2 = planes_z[min(k, nz)]
    if n_out == 1:
        for t in range(1, m - 1):
            ax = poly[t, 0] - poly[0, 0]
            ay = poly[t, 1] - poly[0, 1]
            az = poly[t, 2] - poly[0, 2]
            bx = poly[t + 1, 0] - poly[0, 0]
            by = poly[t + 1, 1] - poly[0, 1]
            bz = poly[t + 1, 2] - poly[0, 2]
            sx += 0.5 * (ay * bz - az * by)
            sy += 0.5 * (az * bx - ax * bz)
            sz += 0.5 * (ax * by - ay * bx)
        if i == nx:
            s_face[0][i, j, k] += sx
        elif j == ny:
            s_face[1][i, j, k] += sy
        else:
            s_face[2][i, j, k] += sz
        return n_rec, rec_cell, rec_facet, rec_area
    lo = (lo0, lo1, lo2)
    q0 = np.empty(3)
    for d in range(3):
        q0[d] = poly[0, d] - lo[d]
    mom = np.zeros(3)
    mom2 = np.zeros(3)
    amom = np.zeros(3)
    a_piece = 0.0
    for t in range(1, m - 1):
        ax = poly[t, 0] - poly[0, 0]
        ay = poly[t, 1] - poly[0, 1]
        az = poly[t, 2] - poly[0, 2]
        bx = poly[t + 1, 0] - poly[0, 0]
        by = poly[t + 1, 1] - poly[0, 1]
        bz = poly[t + 1, 2] - poly[0, 2]
        tx = 0.5 * (ay * bz - az * by)
        ty = 0.5 * (az * bx - ax * bz)
        tz = 0.5 * (ax * by - ay * bx)
        sx += tx
        sy += ty
        sz += tz
        ta = tx * nrm[0] + ty * nrm[1] + tz * nrm[2]
        a_piece += ta
        st = (tx, ty, tz)
        for d in range(3):
            a = q0[d]
            b = poly[t, d] - lo[d]
            c = poly[t + 1, d] - lo[d]
            mom[d] += st[d] * (a + b + c) / 3.0
            mom2[d] += st[d] * (a * a + b * b + c * c + a * b + b * c + c * a) / 12.0
            amom[d] += ta * (a + b + c) / 3.0
    s_face[0][i, j, k] += sx
    s_face[1][i, j, k] += sy
    s_face[2][i, j, k] += sz
    for d in range(3):
        moment[i, j, k, d] += mom[d]
        moment2[i, j, k, d] += mom2[d]
        area_moment[i, j, k, d] += amom[d]
    area[i, j, k] += a_piece
    if n_rec == rec_cell.shape[0]:
        grow = 2 * rec_cell.shape[0]
        c2 = np.empty(grow, dtype=rec_cell.dtype)
        f2 = np.empty(grow, dtype=rec_facet.dtype)
        a2 = np.empty(grow)
        c2[:n_rec] = rec_cell
        f2[:n_rec] = rec_facet
        a2[:n_rec] = rec_area
        rec_cell, rec_facet, rec_area = c2, f2, a2
    rec_cell[n_rec] = (i * ny + j) * nz + k
    rec_facet[n_rec] = f
    rec_area[n_rec] = a_piece
    return n_rec + 1, rec_cell, rec_facet, rec_area


@njit(cache=True)
def clip_surface(triangles, normals, planes_x, planes_y, planes_z):
    """Clip all facets into the grid and accumulate the per-cell surface integrals.

    Returns (s_x, s_y, s_z, moment, moment2, area, area_moment, rec_cell, rec_facet, rec_area):
    s_d has the shape of the d-face array, its last index along d being the overflow bin.
    """
    nx = planes_x.shape[0] - 1
    ny = planes_y.shape[0] - 1
    nz = planes_z.shape[0] - 1
    shape = np.array([nx, ny, nz])
    s_x = np.zeros((nx + 1, ny, nz))
    s_y = np.zeros((nx, ny + 1, nz))
    s_z = np.zeros((nx, ny, nz + 1))
    s_face = (s_x, s_y, s_z)
    moment = np.zeros((nx, ny, nz, 3))
    moment2 = np.zeros((nx, ny, nz, 3))
    area = np.zeros((nx, ny, nz))
    area_moment = np.zeros((nx, ny, nz, 3))
    n_rec = 0
    cap = max(16, 4 * triangles.shape[0])
    rec_cell = np.empty(cap, dtype=np.int64)
    rec_facet = np.empty(cap, dtype=np.int64)
    rec_area = np.empty(cap)

    tri = np.empty((MAX_VERTS, 3))
    rest_x = np.empty((MAX_VERTS, 3))
    piece_x = np.empty((MAX_VERTS, 3))
    rest_y = np.empty((MAX_VERTS, 3))
    piece_y = np.empty((MAX_VERTS, 3))
    rest_z = np.empty((MAX_VERTS, 3))
    piece_z = np.empty((MAX_VERTS, 3))
    tmp = np.empty((MAX_VERTS, 3))

    for f in range(triangles.shape[0]):
        nrm = normals[f]
        for v in range(3):
            tri[v, :] = triangles[f, v]
        i0, i1 = _slab_range(tri, 3, 0, planes_x, nrm[0])
        if i1 < 0 or i0 > nx:
            continue
        m_rest_x = 3
        rest_x[:3] = tri[:3]
        for i in range(i0, i1 + 1):
            if i < i1:
                m_px, m_rest_x = _split(rest_x, m_rest_x, 0, planes_x[i + 1], piece_x, tmp)
                rest_x[:m_rest_x] = tmp[:m_rest_x]
            else:
                m_px = m_rest_x
                piece_x[:m_px] = rest_x[:m_px]
            if i < 0 or m_px < 3:
                continue
            j0, j1 = _slab_range(piece_x, m_px, 1, planes_y, nrm[1])
            if j1 < 0 or j0 > ny:
                continue
            m_rest_y = m_px
            rest_y[:m_px] = piece_x[:m_px]
            for j in range(j0, j1 + 1):
                if i == nx and j == ny:
                    break
                if j < j1:
                    m_py, m_rest_y = _split(rest_y, m_rest_y, 1, planes_y[j + 1], piece_y, tmp)
                    rest_y[:m_rest_y] = tmp[:m_rest_y]
                else:
                    m_py = m_rest_y
                    piece_y[:m_py] = rest_y[:m_py]
                if j < 0 or m_py < 3:
                    continue
                k0, k1 = _slab_range(piece_y, m_py, 2, planes_z, nrm[2])
                if k1 < 0 or k0 > nz:
                    continue
                m_rest_z = m_py
                rest_z[:m_py] = piece_y[:m_py]
                for k in range(k0, k1 + 1):
                    if k < k1:
                        m_pz, m_rest_z = _split(rest_z, m_rest_z, 2, planes_z[k + 1], piece_z, tmp)
                        rest_z[:m_rest_z] = tmp[:m_rest_z]
                    else:
                        m_pz = m_rest_z
                        piece_z[:m_pz] = rest_z[:m_pz]
                    if k < 0 or m_pz < 3:
                        continue
                    n_rec, rec_cell, rec_facet, rec_area = _accumulate_piece(
                        piece_z, m_pz, i, j, k, f, nrm, shape, planes_x, planes_y, planes_z,
                        s_face, moment, moment2, area, area_moment, rec_cell, rec_facet, rec_area, n_rec)
    return (s_x, s_y, s_z, moment, moment2, area, area_moment,
            rec_cell[:n_rec].copy(), rec_facet[:n_rec].copy(), rec_area[:n_rec].copy())


@njit(cache=True)
def count_wall_sheets(piece_ptr, piece_facet, facet_vertices):
    """Connected wall sheets per cell: pieces whose facets share a mesh vertex belong to one sheet.

    ``piece_ptr`` is the CSR pointer (cell -> pieces), ``piece_facet`` the facet of each piece,
    ``facet_vertices`` (F, 3) the facets' corner indices in a shared vertex numbering.  A shared
    vertex (not only a shared edge) joins two pieces, so a surface stays one sheet across a
    T-junction whose zero-area closing facet was dropped.  The two faces of a thin plate share
    no vertex inside the cell and count as two.  Per cell, the pieces' corners are sorted by
    vertex index and equal neighbours are joined (union-find): O(m log m) for m pieces.
    """
    n_cells = piece_ptr.shape[0] - 1
    sheets = np.zeros(n_cells, dtype=np.int32)
    parent = np.empty(64, dtype=np.int64)
    corner = np.empty(3 * 64, dtype=np.int64)
    for c in range(n_cells):
        a = piece_ptr[c]
        m = piece_ptr[c + 1] - a
        if m == 0:
            continue
        if m > parent.shape[0]:
            parent = np.empty(2 * m, dtype=np.int64)
            corner = np.empty(6 * m, dtype=np.int64)
        for u in range(m):
            parent[u] = u
            for p in range(3):
                corner[3 * u + p] = facet_vertices[piece_facet[a + u], p]
        order = np.argsort(corner[:3 * m])
        for t in range(1, 3 * m):
            if corner[order[t]] != corner[order[t - 1]]:
                continue
            ru = order[t] // 3
            rv = order[t - 1] // 3
            while parent[ru] != ru:  # roots, halving the paths on the way
                parent[ru] = parent[parent[ru]]
                ru = parent[ru]
            while parent[rv] != rv:
                parent[rv] = parent[parent[rv]]
                rv = parent[rv]
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
        count = 0
        for u in range(m):
            if parent[u] == u:
                count += 1
        sheets[c] = count
    return sheets
