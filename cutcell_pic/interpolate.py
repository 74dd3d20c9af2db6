"""Trilinear weights between parcels and the grid's staggered lattices, that never reach through walls.

A point sees the 2×2×2 nodes of a lattice around it: cell centres (ε_g, v_s, ε_s) or the d-faces
(velocity component d, ∂p/∂x_d, ∇τ_d).  A node counts only when it holds fluid (κ > 0 for a
cell, open area > 0 for a face) and its cell — for a face, one of its two cells — is reachable
from the point's own cell through open faces inside the 3×3×3 block around it (``reach`` bit
masks, precomputed once).  The weights of the nodes that count are renormalized to sum to one,
so the interpolation is exact for linear fields wherever all eight nodes count (regular regions),
and the same weights deposit parcel quantities back (conservative to round-off).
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
def locate(x, lo, inv_h, shape):
    """Cell index of point x (clamped into the grid)."""
    i = min(max(int(np.floor((x[0] - lo[0]) * inv_h[0])), 0), shape[0] - 1)
    j = min(max(int(np.floor((x[1] - lo[1]) * inv_h[1])), 0), shape[1] - 1)
    k = min(max(int(np.floor((x[2] - lo[2]) * inv_h[2])), 0), shape[2] - 1)
    return i, j, k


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


@njit(cache=True, error_model="numpy")
def lattice_weights(x, lattice, lo, inv_h, shape, kappa, aperture, reach, cell, idx, w):
    """Flat node indices ``idx[8]`` and weights ``w[8]`` of lattice ``lattice`` around point x.

    lattice = -1: cell centres; 0, 1, 2: the x-, y-, z-faces.  Returns the number of nodes that
    count (0 when none does: the caller then falls back to the point's own cell).
    """
    ci, cj, ck = cell
    mask = reach[ci, cj, ck]
    nx, ny, nz = shape[0], shape[1], shape[2]
    sx = nx + (1 if lattice == 0 else 0)
    sy = ny + (1 if lattice == 1 else 0)
    sz = nz + (1 if lattice == 2 else 0)
    s0 = (x[0] - lo[0]) * inv_h[0] - (0.0 if lattice == 0 else 0.5)
    s1 = (x[1] - lo[1]) * inv_h[1] - (0.0 if lattice == 1 else 0.5)
    s2 = (x[2] - lo[2]) * inv_h[2] - (0.0 if lattice == 2 else 0.5)
    i0, fx = _axis_nodes(s0, sx)
    j0, fy = _axis_nodes(s1, sy)
    k0, fz = _axis_nodes(s2, sz)
    total = 0.0
    m = 0
    for a in range(2):
        ii = i0 + a
        wa = fx if a == 1 else 1.0 - fx
        if ii >= sx or wa == 0.0:
            continue
        for b in range(2):
            jj = j0 + b
            wb = fy if b == 1 else 1.0 - fy
            if jj >= sy or wb == 0.0:
                continue
            for c in range(2):
                kk = k0 + c
                wc = fz if c == 1 else 1.0 - fz
                if kk >= sz or wc == 0.0:
                    continue
                if lattice < 0:
                    ok = kappa[ii, jj, kk] > 0.0 and _reached(mask, ii - ci, jj - cj, kk - ck)
                else:
                    ok = aperture[ii, jj, kk] > 0.0 and _face_reached(mask, lattice, ii - ci, jj - cj, kk - ck)
                if not ok:
                    continue
                idx[m] = (ii * sy + jj) * sz + kk
                w[m] = wa * wb * wc
                total += w[m]
                m += 1
    for q in range(m):
        w[q] /= total
    return m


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
def gather(field_flat, idx, w, m):
    total = 0.0
    for q in range(m):
        total += w[q] * field_flat[idx[q]]
    return total


@njit(cache=True, error_model="numpy")
def interior_cells(kappa, ax, ay, az):
    """Cells whose whole 3×3×3 block is regular fluid with every face open: there all eight
    nodes of every lattice count, and `plain_weights` gives the same weights faster."""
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
def plain_weights(x, lattice, lo, inv_h, shape, idx, w):
    """The eight trilinear nodes and weights of a lattice around x, with no wall checks."""
    sy = shape[1] + (1 if lattice == 1 else 0)
    sz = shape[2] + (1 if lattice == 2 else 0)
    s0 = (x[0] - lo[0]) * inv_h[0] - (0.0 if lattice == 0 else 0.5)
    s1 = (x[1] - lo[1]) * inv_h[1] - (0.0 if lattice == 1 else 0.5)
    s2 = (x[2] - lo[2]) * inv_h[2] - (0.0 if lattice == 2 else 0.5)
    i0 = int(np.floor(s0))
    j0 = int(np.floor(s1))
    k0 = int(np.floor(s2))
    fx, fy, fz = s0 - i0, s1 - j0, s2 - k0
    m = 0
    for a in range(2):
        wa = fx if a == 1 else 1.0 - fx
        for b in range(2):
            wb = fy if b == 1 else 1.0 - fy
            for c in range(2):
                idx[m] = ((i0 + a) * sy + j0 + b) * sz + k0 + c
                w[m] = wa * wb * (fz if c == 1 else 1.0 - fz)
                m += 1
    return 8


@njit(cache=True, inline="always", error_model="numpy")
def node_weights(x, lattice, plain, lo, inv_h, shape, kappa, aperture, reach, cell, idx, w):
    """`plain_weights` in interior cells, `lattice_weights` elsewhere; a point whose cell lattice has
    no node that counts falls back to its own cell (weight one)."""
    if plain:
        return plain_weights(x, lattice, lo, inv_h, shape, idx, w)
    m = lattice_weights(x, lattice, lo, inv_h, shape, kappa, aperture, reach, cell, idx, w)
    if m == 0 and lattice < 0:
        idx[0] = (cell[0] * shape[1] + cell[1]) * shape[2] + cell[2]
        w[0] = 1.0
        m = 1
    return m
