"""Trilinear weights between parcels and the grid's staggered lattices, that never reach through walls.

A point sees the 2×2×2 nodes of a lattice around it: cell centres (ε_s, v_s, and ∇p as the mean of
each cell's face gradients, so that the parcels' pressure force is the gas's reaction) or the
d-faces (velocity component d, ∂τ/∂x_d, ∂χ/∂x_d).  A node counts only when it holds fluid (κ > 0 for a
cell, open area > 0 for a face) and its cell — for a face, one of its two cells — is reachable
from the point's own cell through open faces inside the 3×3×3 block around it (`reach_masks`);
`node_masks` holds both tests as one bit per node and cell, precomputed once.  The weights of the nodes that count are renormalized to sum to one,
so the interpolation is exact for linear fields wherever all eight nodes count (regular regions),
and the same weights deposit parcel quantities back (conservative to round-off).

Two paths give these weights.  In interior cells (`interior_cells`: the whole 3×3×3 block regular
and open) all eight nodes count and the kernels compute the plain trilinear weights in place
(`plain_corner`, `trilinear_node`, `gather_plain`), with no node lists; so do they, renormalized, at
a point elsewhere whose eight nodes all count on every lattice (`counts_all_nodes`: the same numbers
as the node lists, bit for bit).  Elsewhere `wall_stencil` lists the nodes that count for all four
lattices at once (`gather_rows` reads them).  Hot helpers
take scalars where they can: per-parcel calls that pass many arrays pay numba's reference counts.
"""

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def reach_masks(kappa, ax, ay, az):
    """Per cell, a 27-bit mask of the cells of its 3×3×3 block it reaches through open faces.

    Bit (di+1)·9 + (dj+1)·3 + (dk+1) is set for the neighbour (i+di, j+dj, k+dk).
    """
    nx, ny, nz = kappa.shape
    masks = np.zeros((nx, ny, nz), dtype=np.int64)
    queue = np.empty(27, dtype=np.int64)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if kappa[i, j, k] <= 0.0:
                    continue
                seen = 1 << 13
                queue[0] = 13
                head, tail = 0, 1
                while head < tail:
                    b = queue[head]
                    head += 1
                    bi, bj, bk = b // 9 - 1, (b // 3) % 3 - 1, b % 3 - 1
                    ci, cj, ck = i + bi, j + bj, k + bk
                    for d in range(3):
                        for s in (-1, 1):
                            ni, nj, nk = bi, bj, bk
                            if d == 0:
                                ni += s
                            elif d == 1:
                                nj += s
                            else:
                                nk += s
                            if ni < -1 or ni > 1 or nj < -1 or nj > 1 or nk < -1 or nk > 1:
                                continue
                            gi, gj, gk = i + ni, j + nj, k + nk
                            if gi < 0 or gj < 0 or gk < 0 or gi >= nx or gj >= ny or gk >= nz:
                                continue
                            if d == 0:
                                a = ax[max(ci, gi), cj, ck]
                            elif d == 1:
                                a = ay[ci, max(cj, gj), ck]
                            else:
                                a = az[ci, cj, max(ck, gk)]
                            nbit = (ni + 1) * 9 + (nj + 1) * 3 + (nk + 1)
                            if a > 0.0 and kappa[gi, gj, gk] > 0.0 and not (seen >> nbit) & 1:
                                seen |= 1 << nbit
                                queue[tail] = nbit
                                tail += 1
                masks[i, j, k] = seen
    return masks


@njit(cache=True, inline="always", error_model="numpy")
def _cell_index(s, n):
    """Cell along one axis of the point s cell widths above the grid's low side (clamped)."""
    return min(max(int(np.floor(s)), 0), n - 1)


@njit(cache=True, inline="always", error_model="numpy")
def _axis_nodes(s, n_nodes):
    """Lower node and weight of the upper node along one axis (s in node units)."""
    if n_nodes == 1:
        return 0, 0.0
    i0 = int(np.floor(s))
    if i0 < 0:
        return 0, 0.0
    if i0 >= n_nodes - 1:
        return n_nodes - 2, 1.0
    return i0, s - i0


@njit(cache=True, inline="always", error_model="numpy")
def grid_coordinates(x0, x1, x2, lo, inv_h, shape):
    """Point x in cell widths from the grid's low corner, (s0, s1, s2), and its cell (clamped)."""
    s0, s1, s2 = (x0 - lo[0]) * inv_h[0], (x1 - lo[1]) * inv_h[1], (x2 - lo[2]) * inv_h[2]
    return s0, s1, s2, _cell_index(s0, shape[0]), _cell_index(s1, shape[1]), _cell_index(s2, shape[2])


@njit(cache=True, inline="always", error_model="numpy")
def _plain_axis(s, face_axis):
    """Lower node and upper-node weight along one axis, unclamped: s on a face lattice of this
    axis, s − ½ on a cell-centre one."""
    t = s if face_axis else s - 0.5
    i0 = int(np.floor(t))
    return i0, t - i0


@njit(cache=True, inline="always", error_model="numpy")
def plain_corner(s0, s1, s2, lattice, shape, clamp):
    """Lower corner (i0, j0, k0), fractions (fx, fy, fz) and node counts (sy, sz) of the eight
    trilinear nodes of a lattice around the point s (-1: cell centres, d: the d-faces), with no
    wall checks; with ``clamp`` the nodes clamped at the box as `_wall_weights` clamps them
    (`_axis_nodes`), else with no box checks either (interior cells)."""
    sy, sz = shape[1] + (1 if lattice == 1 else 0), shape[2] + (1 if lattice == 2 else 0)
    if clamp:
        i0, fx = _axis_nodes(s0 if lattice == 0 else s0 - 0.5, shape[0] + (1 if lattice == 0 else 0))
        j0, fy = _axis_nodes(s1 if lattice == 1 else s1 - 0.5, sy)
        k0, fz = _axis_nodes(s2 if lattice == 2 else s2 - 0.5, sz)
    else:
        i0, fx = _plain_axis(s0, lattice == 0)
        j0, fy = _plain_axis(s1, lattice == 1)
        k0, fz = _plain_axis(s2, lattice == 2)
    return i0, j0, k0, fx, fy, fz, sy, sz


@njit(cache=True, inline="always", error_model="numpy")
def trilinear_node(q, i0, j0, k0, fx, fy, fz, sy, sz):
    """Flat index and weight of node q (0 … 7, bits a b c = upper in x, y, z) above the corner."""
    a, b, c = q >> 2, (q >> 1) & 1, q & 1
    wa = fx if a == 1 else 1.0 - fx
    wb = fy if b == 1 else 1.0 - fy
    wc = fz if c == 1 else 1.0 - fz
    return ((i0 + a) * sy + j0 + b) * sz + k0 + c, wa * wb * wc


@njit(cache=True, error_model="numpy")
def node_masks(kappa, ax, ay, az):
    """Per cell and lattice r (0: the cell centres, 1 + d: the d-faces), the 27-bit mask of the nodes
    that count for a point in the cell: bit (di+1)·9 + (dj+1)·3 + (dk+1) is set for the node at offset
    (di, dj, dk) from the cell (on the d-faces offset 0 along d is the cell's low face).

    A node counts when it holds fluid (κ > 0 for a cell, open area > 0 for a face) and its cell — for
    a face, one of its two cells — is reached through open faces (`reach_masks`).  Precomputed once
    so that `wall_stencil` tests a bit instead of the fields and the reach of every node.
    """
    nx, ny, nz = kappa.shape
    reach = reach_masks(kappa, ax, ay, az)
    out = np.zeros((nx, ny, nz, 4), dtype=np.int64)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                mask = reach[i, j, k]
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        for dk in range(-1, 2):
                            bit = 1 << ((di + 1) * 9 + (dj + 1) * 3 + (dk + 1))
                            a, b, c = i + di, j + dj, k + dk
                            if a < 0 or b < 0 or c < 0 or a > nx or b > ny or c > nz:
                                continue
                            inside = a < nx and b < ny and c < nz
                            if inside and kappa[a, b, c] > 0.0 and _reached(mask, di, dj, dk):
                                out[i, j, k, 0] |= bit
                            if b < ny and c < nz and ax[a, b, c] > 0.0 and _face_reached(mask, 0, di, dj, dk):
                                out[i, j, k, 1] |= bit
                            if a < nx and c < nz and ay[a, b, c] > 0.0 and _face_reached(mask, 1, di, dj, dk):
                                out[i, j, k, 2] |= bit
                            if a < nx and b < ny and az[a, b, c] > 0.0 and _face_reached(mask, 2, di, dj, dk):
                                out[i, j, k, 3] |= bit
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _wall_weights(s0, s1, s2, lattice, shape, bits, ci, cj, ck, idx, w, base):
    """The nodes of a lattice around the point at node coordinates (s0, s1, s2) that count, into
    idx/w[base:]; returns their number.

    ``bits``: the `node_masks` entry of the point's cell (ci, cj, ck) for this lattice.  The
    trilinear weights of the nodes that count are renormalized to sum to one.  The node offsets
    from the cell lie in −1 … 1 (0 … 1 along d on the d-faces): `_axis_nodes` clamps at the box.
    """
    sx = shape[0] + (1 if lattice == 0 else 0)
    sy = shape[1] + (1 if lattice == 1 else 0)
    sz = shape[2] + (1 if lattice == 2 else 0)
    i0, fx = _axis_nodes(s0, sx)
    j0, fy = _axis_nodes(s1, sy)
    k0, fz = _axis_nodes(s2, sz)
    total = 0.0
    m = base
    for a in range(2):
        wa = fx if a == 1 else 1.0 - fx
        if wa == 0.0:
            continue
        for b in range(2):
            wb = fy if b == 1 else 1.0 - fy
            if wb == 0.0:
                continue
            for c in range(2):
                wc = fz if c == 1 else 1.0 - fz
                bit = (i0 + a - ci + 1) * 9 + (j0 + b - cj + 1) * 3 + (k0 + c - ck + 1)
                if wc == 0.0 or not (bits >> bit) & 1:
                    continue
                idx[m] = ((i0 + a) * sy + j0 + b) * sz + k0 + c
                w[m] = wa * wb * wc
                total += w[m]
                m += 1
    inv_total = 1.0 / total  # one division, not one a node
    for q in range(base, m):
        w[q] *= inv_total
    return m - base


@njit(cache=True, inline="always", error_model="numpy")
def _reached(mask, di, dj, dk):
    if di < -1 or di > 1 or dj < -1 or dj > 1 or dk < -1 or dk > 1:
        return False
    return (mask >> ((di + 1) * 9 + (dj + 1) * 3 + (dk + 1))) & 1 == 1


@njit(cache=True, inline="always", error_model="numpy")
def _face_reached(mask, d, di, dj, dk):
    """A d-face (offset from the point's cell) counts if the cell on either side is reached."""
    if _reached(mask, di, dj, dk):
        return True
    if d == 0:
        return _reached(mask, di - 1, dj, dk)
    if d == 1:
        return _reached(mask, di, dj - 1, dk)
    return _reached(mask, di, dj, dk - 1)


@njit(cache=True, inline="always", error_model="numpy")
def gather_rows(pack, idx, w, base, m):
    """Σ_q w_q pack[idx_q, 0:4] over the m listed nodes from slot ``base`` of a (nodes, 4) pack
    (the four values of a node share a cache line; sums kept in registers)."""
    g = (0.0, 0.0, 0.0, 0.0)
    for q in range(base, base + m):
        g = _plus_row(g, w[q], pack, idx[q])
    return g


@njit(cache=True, inline="always", error_model="numpy")
def _plus_row(g, wq, pack, row):
    """g + w_q pack[row, 0:4] (a 4-tuple)."""
    r = np.uint64(row)  # an unsigned index skips numba's negative-index wraparound (rows are never negative)
    return g[0] + wq * pack[r, 0], g[1] + wq * pack[r, 1], g[2] + wq * pack[r, 2], g[3] + wq * pack[r, 3]


@njit(cache=True, error_model="numpy")
def interior_cells(kappa, ax, ay, az):
    """Cells whose whole 3×3×3 block is regular fluid with every face open: there all eight
    nodes of every lattice count, and the plain trilinear weights are the weights."""
    nx, ny, nz = kappa.shape
    ok = np.zeros((nx, ny, nz), dtype=np.bool_)
    for i in range(1, nx - 1):
        for j in range(1, ny - 1):
            for k in range(1, nz - 1):
                good = True
                for a in range(i - 1, i + 2):
                    for b in range(j - 1, j + 2):
                        for c in range(k - 1, k + 2):
                            if (kappa[a, b, c] < 1.0 or ax[a, b, c] < 1.0 or ax[a + 1, b, c] < 1.0
                                    or ay[a, b, c] < 1.0 or ay[a, b + 1, c] < 1.0
                                    or az[a, b, c] < 1.0 or az[a, b, c + 1] < 1.0):
                                good = False
                ok[i, j, k] = good
    return ok


@njit(cache=True, inline="always", error_model="numpy")
def gather_plain(pack, s0, s1, s2, lattice, shape, renormalize):
    """`gather_rows` over the eight plain trilinear nodes of a lattice around the point s; with
    ``renormalize`` as `_wall_weights` weighs them where they all count: clamped at the box
    (`plain_corner`) and divided by their sum (`plain_weight`)."""
    i0, j0, k0, fx, fy, fz, sy, sz = plain_corner(s0, s1, s2, lattice, shape, renormalize)
    inv_total = 1.0 / trilinear_total(fx, fy, fz) if renormalize else 1.0
    g = (0.0, 0.0, 0.0, 0.0)
    for q in range(8):
        row, wq = trilinear_node(q, i0, j0, k0, fx, fy, fz, sy, sz)
        g = _plus_row(g, plain_weight(wq, inv_total, renormalize), pack, row)
    return g


@njit(cache=True, inline="always", error_model="numpy")
def trilinear_total(fx, fy, fz):
    """Σ_q of the eight trilinear weights, summed in node order as `_wall_weights` sums them (1 up
    to round-off)."""
    total = 0.0
    for q in range(8):
        total += trilinear_node(q, 0, 0, 0, fx, fy, fz, 0, 0)[1]
    return total


@njit(cache=True, inline="always", error_model="numpy")
def plain_weight(wq, inv_total, renormalize):
    """w_q, or w_q / Σw (as w_q · (1/Σw), the product `_wall_weights` forms) with ``renormalize``."""
    return wq * inv_total if renormalize else wq


BLOCK_BITS = 0b11011 | 0b11011 << 9  # the 2×2×2 nodes above offset (-1, -1, -1) in a `node_masks` entry


@njit(cache=True, inline="always", error_model="numpy")
def counts_all_nodes(s0, s1, s2, ci, cj, ck, shape, nodes):
    """True when every lattice's eight trilinear nodes (clamped at the box) around the point s in cell
    (ci, cj, ck) count (``nodes``: the `node_masks`).  Then `wall_stencil` would list them all (less
    those of weight zero) and weigh them w_q / Σw: the plain weights with ``renormalize`` (in
    `gather_plain`) give the same numbers bit for bit, without the node lists.  Holds in most
    regular cells next to a wall for the half of the cell facing away from it, and in the cells
    along the box faces."""
    for r in range(4):
        i0, j0, k0, _, _, _, _, _ = plain_corner(s0, s1, s2, r - 1, shape, True)
        di, dj, dk = i0 - ci, j0 - cj, k0 - ck  # the corner's offset from the cell: −1 or 0 for a 2×2×2 block
        if di < -1 or di > 0 or dj < -1 or dj > 0 or dk < -1 or dk > 0:
            return False
        shift = (di + 1) * 9 + (dj + 1) * 3 + (dk + 1)
        if (nodes[ci, cj, ck, r] >> shift) & BLOCK_BITS != BLOCK_BITS:
            return False
    return True


@njit(cache=True, error_model="numpy")
def wall_stencil(s0, s1, s2, ci, cj, ck, shape, nodes, idx, w, m):
    """Nodes and weights of the four lattices around the point s in a cell (ci, cj, ck) next to a
    wall (``nodes``: the `node_masks`): row r fills idx/w[8r:8r + m[r]], r = 0 the cell centres,
    r = 1 + d the d-faces (`_wall_weights`).  A point whose cell lattice has no node that counts
    falls back to its own cell (weight one)."""
    c0, c1, c2 = s0 - 0.5, s1 - 0.5, s2 - 0.5
    m[0] = _wall_weights(c0, c1, c2, -1, shape, nodes[ci, cj, ck, 0], ci, cj, ck, idx, w, 0)
    if m[0] == 0:
        idx[0] = (ci * shape[1] + cj) * shape[2] + ck
        w[0] = 1.0
        m[0] = 1
    m[1] = _wall_weights(s0, c1, c2, 0, shape, nodes[ci, cj, ck, 1], ci, cj, ck, idx, w, 8)
    m[2] = _wall_weights(c0, s1, c2, 1, shape, nodes[ci, cj, ck, 2], ci, cj, ck, idx, w, 16)
    m[3] = _wall_weights(c0, c1, s2, 2, shape, nodes[ci, cj, ck, 3], ci, cj, ck, idx, w, 24)
