"""Numba kernels of the gas solver on the staggered (MAC) cut-cell grid.

Velocity component d lives on the d-faces (array shape = grid shape + e_d), pressure in the
cells.  Kernels take plain arrays; `gas.GasSolver` holds them and the choices.
"""

import numpy as np
from numba import njit

from .boundary import INFLOW, OUTFLOW, WALL_NOSLIP, WALL_SLIP

THETA_MIN = 1e-3  # smallest wall distance (in spacings) a velocity node may see

LINK_NONE, LINK_NODE, LINK_DIRICHLET, LINK_NEUMANN, LINK_INFLOW = 0, 1, 2, 3, 4
SURFACE_WALL, SURFACE_INFLOW, SURFACE_OUTLET = 0, 1, 2  # what a grid line crosses (a wall or a surface patch)


@njit(cache=True, inline="always")
def _shift(i, j, k, axis, delta):
    if axis == 0:
        return i + delta, j, k
    if axis == 1:
        return i, j + delta, k
    return i, j, k + delta


@njit(cache=True, inline="always")
def _get(i, j, k, axis):
    if axis == 0:
        return i
    if axis == 1:
        return j
    return k


@njit(cache=True)
def _link(d, e, side, i, j, k, active, inside, aperture, theta, crossed, node_surface, shape_c, periodic,
          box_kind, slip_walls):
    """The neighbour of velocity node (i, j, k) of component d in direction e (side ±1).

    Returns (kind, flat index of the neighbour node or -1, distance in spacings).  A node in
    the fluid sees the wall where the grid line crosses the surface (exact, from ray casting);
    a node whose face centre lies in the solid (open face, centre covered) sees the wall at half
    its open fraction.  Box faces: no-slip walls and inlets are walls half a spacing away,
    free-slip walls and outlets zero-gradient.  Surface patches likewise: where the line crosses
    an outlet facet (``crossed``; ``node_surface`` for a covered face centre) the link is
    zero-gradient, where it crosses an inflow facet it is a wall moving at the inflow velocity
    (LINK_INFLOW, a Dirichlet link whose value the caller supplies).
    """
    sx, sy, sz = active.shape
    n_e = shape_c[e]
    ii, jj, kk = _shift(i, j, k, e, side)
    q = _get(ii, jj, kk, e)
    limit = n_e + 1 if (e == d and not periodic[e]) else n_e
    if q < 0 or q >= limit:
        if periodic[e]:
            q = q % n_e
            if e == 0:
                ii = q
            elif e == 1:
                jj = q
            else:
                kk = q
        elif e == d:
            return LINK_DIRICHLET, -1, 1.0
        else:
            t0 = 0 if e != 0 else 1
            t1 = 2 if e != 2 else 1
            a0 = _get(i, j, k, t0)
            a1 = _get(i, j, k, t1)
            if t0 == d:
                a0 = min(a0, shape_c[d] - 1)
            if t1 == d:
                a1 = min(a1, shape_c[d] - 1)
            kind = box_kind[a0, a1]
            if kind == WALL_NOSLIP or kind == INFLOW:
                return LINK_DIRICHLET, -1, 0.5
            return LINK_NEUMANN, -1, 1.0
    flat = (ii * sy + jj) * sz + kk
    if not inside[i, j, k]:
        if active[ii, jj, kk] and inside[ii, jj, kk]:
            return LINK_NODE, flat, 1.0
        surface = node_surface[i, j, k]
        if surface == SURFACE_OUTLET or (slip_walls and surface == SURFACE_WALL):
            return LINK_NEUMANN, -1, 1.0
        kd = LINK_INFLOW if surface == SURFACE_INFLOW else LINK_DIRICHLET
        return kd, -1, max(0.5 * aperture[i, j, k], THETA_MIN)
    th = theta[i, j, k]
    if th < 1.0:
        surface = crossed[i, j, k]
        if surface == SURFACE_OUTLET:
            return LINK_NEUMANN, -1, 1.0
        if surface == SURFACE_INFLOW:
            return LINK_INFLOW, -1, max(th, THETA_MIN)
        if slip_walls:
            return LINK_NEUMANN, -1, 1.0
        return LINK_DIRICHLET, -1, max(th, THETA_MIN)
    if active[ii, jj, kk]:
        return LINK_NODE, flat, 1.0
    # an inactive neighbour without a crossing: a closed face (wall on a grid plane) or a box face value
    return LINK_DIRICHLET, flat, 1.0


@njit(cache=True)
def build_stencil(d, active, inside, aperture, theta_up, theta_dn, crossed_up, crossed_dn, node_surface, shape_c,
                  periodic, box_lo, box_hi, slip_walls):
    """Static neighbourhood of every active velocity node of component d (the geometry does not move).

    Returns (nodes, nb, kind, dist, trans, cell_lo, cell_hi): for node n (flat index nodes[n] into
    the d-face array) and link l = 2e + (0: −, 1: +), the neighbour's flat index nb[n, l] (-1 for
    a wall), its kind (LINK_*), its distance in spacings; trans[n, e, :] the four e-faces around
    the node (flat indices into the e-face array, -1 where none) and the two cells it separates.
    """
    sx, sy, sz = active.shape
    n_act = 0
    for i in range(sx):
        for j in range(sy):
            for k in range(sz):
                if active[i, j, k]:
                    n_act += 1
    nodes = np.empty(n_act, dtype=np.int64)
    nb = np.full((n_act, 6), -1, dtype=np.int64)
    kind = np.zeros((n_act, 6), dtype=np.int64)
    dist = np.ones((n_act, 6))
    trans = np.full((n_act, 3, 4), -1, dtype=np.int64)
    cell_lo = np.empty(n_act, dtype=np.int64)
    cell_hi = np.empty(n_act, dtype=np.int64)
    nxc, nyc, nzc = shape_c[0], shape_c[1], shape_c[2]
    n = 0
    for i in range(sx):
        for j in range(sy):
            for k in range(sz):
                if not active[i, j, k]:
                    continue
                nodes[n] = (i * sy + j) * sz + k
                for e in range(3):
                    for side in range(2):
                        sgn = 2 * side - 1
                        theta = theta_up[e] if side == 1 else theta_dn[e]
                        crossed = crossed_up[e] if side == 1 else crossed_dn[e]
                        box = box_hi[e] if side == 1 else box_lo[e]
                        kd, q, ds = _link(d, e, sgn, i, j, k, active, inside, aperture, theta, crossed,
                                          node_surface, shape_c, periodic, box, slip_walls)
                        kind[n, 2 * e + side] = kd
                        nb[n, 2 * e + side] = q
                        dist[n, 2 * e + side] = ds
                    if e != d:
                        se = (sx, sy, sz)
                        m = 0
                        for cd in (-1, 0):
                            ci, cj, ck = _shift(i, j, k, d, cd)
                            qd = _get(ci, cj, ck, d)
                            if qd < 0 or qd >= shape_c[d]:
                                if not periodic[d]:
                                    m += 2
                                    continue
                                ci, cj, ck = _shift(ci, cj, ck, d, shape_c[d] if qd < 0 else -shape_c[d])
                            for fe in (0, 1):
                                fi, fj, fk = _shift(ci, cj, ck, e, fe)
                                ey = nyc + (1 if e == 1 else 0)
                                ez = nzc + (1 if e == 2 else 0)
                                trans[n, e, m] = (fi * ey + fj) * ez + fk
                                m += 1
                ci, cj, ck = _shift(i, j, k, d, -1)
                if _get(ci, cj, ck, d) < 0:
                    ci, cj, ck = _shift(ci, cj, ck, d, shape_c[d])
                cell_lo[n] = (ci * nyc + cj) * nzc + ck
                di, dj, dk = i, j, k
                if _get(di, dj, dk, d) >= shape_c[d]:
                    di, dj, dk = _shift(di, dj, dk, d, -shape_c[d])
                cell_hi[n] = (di * nyc + dj) * nzc + dk
                n += 1
    return nodes, nb, kind, dist, trans, cell_lo, cell_hi


@njit(cache=True)
def momentum_system(d, nodes, nb, kind, dist, wall_u, trans, cell_lo, cell_hi, compact, u_d, u_x, u_y, u_z,
                    eps_f, beta_f, vs_f, p, spacing, rho, mu, g_d, dt, rows, cols, vals, diag_out, rhs_out):
    """Implicit momentum equations of the active nodes of component d (backward Euler):

        (ρ ε/Δt + β + μ ε Σ_q c_q) u_P − μ Σ_nodes ε_Pq c_q u_q
            = ρ ε/Δt u^n − ρ ε (u^n·∇)u_d^n − ε ∂p^n/∂x_d + ε ρ g_d + β v_s,d + μ ε Σ_walls c_q u_wall

    Shortley–Weller coefficients c_± = 2 / (h_± (h_+ + h_−)) per direction with the wall at its
    exact distance along the grid line; hybrid central/upwind advection (central where the cell
    Péclet number is below 2; the upwind difference across a link shorter than h/2 is taken over
    h/2, which keeps explicit advection within the regular CFL limit next to cut walls and inlets).
    u_wall is 0 on walls and ``wall_u / ε_f`` on inflow facets (``wall_u``: the superficial inflow
    velocity's d-component, per link).  Writes COO entries
    of the off-diagonal part, the diagonal and the right-hand side; returns the number of entries.
    """
    flat_u = u_d.ravel()
    fx, fy, fz = u_x.ravel(), u_y.ravel(), u_z.ravel()
    flat_p = p.ravel()
    flat_e = eps_f.ravel()
    flat_b = beta_f.ravel()
    flat_v = vs_f.ravel()
    h_d = spacing[d]
    n_entries = 0
    for n in range(nodes.shape[0]):
        f = nodes[n]
        up = flat_u[f]
        ef = flat_e[f]
        diag = 0.0
        rhs = 0.0
        adv = 0.0
        for e in range(3):
            h = spacing[e]
            km, kp = kind[n, 2 * e], kind[n, 2 * e + 1]
            hm, hp = dist[n, 2 * e] * h, dist[n, 2 * e + 1] * h
            vm = up if km == LINK_NEUMANN else (wall_u[n, 2 * e] / ef if nb[n, 2 * e] < 0 else flat_u[nb[n, 2 * e]])
            vp = up if kp == LINK_NEUMANN else (wall_u[n, 2 * e + 1] / ef if nb[n, 2 * e + 1] < 0
                                                else flat_u[nb[n, 2 * e + 1]])
            for side in range(2):
                kd = kp if side == 1 else km
                if kd == LINK_NEUMANN:
                    continue
                hs = hp if side == 1 else hm
                c = 2.0 / (hs * (hp + hm))
                q = nb[n, 2 * e + side]
                if kd == LINK_NODE:
                    ee = 0.5 * (ef + flat_e[q])
                    diag += mu * ee * c
                    rows[n_entries] = n
                    cols[n_entries] = compact[q]
                    vals[n_entries] = -mu * ee * c
                    n_entries += 1
                else:
                    diag += mu * ef * c
                    rhs += mu * ef * c * (vp if side == 1 else vm)
            if e == d:
                ue = up
            else:
                ue = 0.0
                tr = fx if e == 0 else (fy if e == 1 else fz)
                for m in range(4):
                    if trans[n, e, m] >= 0:
                        ue += tr[trans[n, e, m]]
                ue *= 0.25
            if ue == 0.0:
                continue
            peclet = rho * abs(ue) * h / mu if mu > 0 else 1e300
            if peclet < 2.0:  # the implicit viscous diagonal dominates even across short links
                grad = (hm * hm * (vp - up) + hp * hp * (up - vm)) / (hp * hm * (hp + hm))
            elif ue > 0:  # explicit upwind: a link cut short by a wall or inlet counts as half a cell,
                grad = (up - vm) / max(hm, 0.5 * h)  # else its CFL number ue Δt / h_− has no bound
            else:
                grad = (vp - up) / max(hp, 0.5 * h)
            adv += ue * grad
        inertia = rho * ef / dt
        dpdx = (flat_p[cell_hi[n]] - flat_p[cell_lo[n]]) / h_d
        diag_out[n] = inertia + flat_b[f] + diag
        rhs_out[n] = (rhs + inertia * up - rho * ef * adv - ef * dpdx + ef * rho * g_d + flat_b[f] * flat_v[f])
    return n_entries


@njit(cache=True)
def assemble_pressure(unknown, kappa, ax, ay, az, ex, ey, ez, ax_coef, ay_coef, az_coef, usx, usy, usz,
                      spacing, face_areas, periodic, out_lo, out_hi, out_coef_lo, out_coef_hi,
                      cell_source, rows, cols, vals, rhs):
    """Pressure-correction equations, one row per unknown (a cell, or a merged group of cells):

        Σ_f A_f|f| ε_f (ε_f / a_f) (p'_c − p'_nb) / h_f = −Σ_f A_f|f| ε_f u*_f,out + source_c

    ``a_f`` is the predictor's denominator, so the corrected velocity
    u = u* − (ε_f / a_f) ∂p'/∂n satisfies the discrete continuity equation exactly.
    Faces of a box outlet couple to p' = 0 half a spacing away.  Returns the entry count.
    """
    nx, ny, nz = kappa.shape
    n_entries = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                r = unknown[i, j, k]
                if r < 0:
                    continue
                rhs[r] += cell_source[i, j, k]
                for d in range(3):
                    ap = ax if d == 0 else (ay if d == 1 else az)
                    ep = ex if d == 0 else (ey if d == 1 else ez)
                    co = ax_coef if d == 0 else (ay_coef if d == 1 else az_coef)
                    us = usx if d == 0 else (usy if d == 1 else usz)
                    n_d = kappa.shape[d]
                    h = spacing[d]
                    area = face_areas[d]
                    for side in (0, 1):
                        fi, fj, fk = _shift(i, j, k, d, side)
                        a_open = ap[fi, fj, fk] * area
                        if a_open <= 0.0:
                            continue
                        sign = 1.0 if side == 1 else -1.0
                        rhs[r] -= sign * a_open * ep[fi, fj, fk] * us[fi, fj, fk]
                        q = _get(fi, fj, fk, d)
                        boundary = q == 0 or q == n_d
                        if boundary and not periodic[d]:
                            is_out = out_lo[d][_tang(d, 0, i, j, k), _tang(d, 1, i, j, k)] if side == 0 else \
                                out_hi[d][_tang(d, 0, i, j, k), _tang(d, 1, i, j, k)]
                            if is_out:
                                c = a_open * ep[fi, fj, fk] * (out_coef_lo[d] if side == 0 else out_coef_hi[d])[
                                    _tang(d, 0, i, j, k), _tang(d, 1, i, j, k)] / (0.5 * h)
                                rows[n_entries] = r
                                cols[n_entries] = r
                                vals[n_entries] = c
                                n_entries += 1
                            continue
                        if co[fi, fj, fk] <= 0.0:
                            continue
                        ni, nj, nk = _shift(i, j, k, d, 2 * side - 1)
                        qn = _get(ni, nj, nk, d)
                        if qn < 0 or qn >= n_d:
                            ni, nj, nk = _shift(ni, nj, nk, d, n_d if qn < 0 else -n_d)
                        rn = unknown[ni, nj, nk]
                        if rn < 0:
                            continue
                        c = a_open * ep[fi, fj, fk] * co[fi, fj, fk] / h
                        rows[n_entries] = r
                        cols[n_entries] = r
                        vals[n_entries] = c
                        rows[n_entries + 1] = r
                        cols[n_entries + 1] = rn
                        vals[n_entries + 1] = -c
                        n_entries += 2
    return n_entries


@njit(cache=True, inline="always")
def _tang(d, which, i, j, k):
    """Index of cell (i, j, k) along the first (which=0) or second tangential axis of a d-face."""
    if d == 0:
        return j if which == 0 else k
    if d == 1:
        return i if which == 0 else k
    return i if which == 0 else j


@njit(cache=True)
def correct_velocity(d, u_d, u_star, coef, active_or_out, dp, spacing, periodic):
    """u = u* − (ε/a) ∂p'/∂x_d on every face that carries an unknown velocity (p' = 0 at outlets)."""
    sx, sy, sz = u_d.shape
    n_d = dp.shape[d]
    h = spacing[d]
    for i in range(sx):
        for j in range(sy):
            for k in range(sz):
                if not active_or_out[i, j, k]:
                    continue
                q = _get(i, j, k, d)
                li, lj, lk = _shift(i, j, k, d, -1)
                if q == 0 or q == n_d:
                    if periodic[d]:
                        li, lj, lk = _shift(i, j, k, d, n_d - 1 - q)  # the last cell
                        ri, rj, rk = _shift(i, j, k, d, -q)  # the first cell
                        grad = (dp[ri, rj, rk] - dp[li, lj, lk]) / h
                    elif q == 0:
                        grad = (dp[i, j, k] - 0.0) / (0.5 * h)
                    else:
                        grad = (0.0 - dp[li, lj, lk]) / (0.5 * h)
                else:
                    grad = (dp[i, j, k] - dp[li, lj, lk]) / h
                u_d[i, j, k] = u_star[i, j, k] - coef[i, j, k] * grad


@njit(cache=True)
def lower_band(indptr, indices, data, position, band):
    """Add the lower triangle of a symmetric CSC matrix, rows and columns renumbered by
    ``position`` (old → new), to LAPACK's lower band storage: band[i − j, j] += a_ij for
    j ≤ i ≤ j + w, w = len(band) − 1.  False where an entry lies outside the band."""
    w = band.shape[0] - 1
    for col in range(indptr.shape[0] - 1):
        j = position[col]
        for q in range(indptr[col], indptr[col + 1]):
            i = position[indices[q]]
            if i >= j:
                if i - j > w:
                    return False
                band[i - j, j] += data[q]
    return True


@njit(cache=True)
def gauss_seidel(rows, cols, vals, diag, rhs, x, tol, max_sweeps):
    """Solve (diag + off-diagonal COO entries, grouped by row) x = rhs in place by Gauss–Seidel.

    Tried only when the rows are diagonally dominant by a factor of two or more (then each sweep
    cuts the error at least in half); returns True when the largest update falls below
    ``tol`` × max |x|, False (x unusable) otherwise.
    """
    n = diag.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for e in range(rows.shape[0]):
        ptr[rows[e] + 1] += 1
    for r in range(n):
        ptr[r + 1] += ptr[r]
        off = 0.0
        for e in range(ptr[r], ptr[r + 1]):
            off += abs(vals[e])
        if 2.0 * off > diag[r]:
            return False
    for _ in range(max_sweeps):
        change = 0.0
        size = 0.0
        for r in range(n):
            acc = rhs[r]
            for e in range(ptr[r], ptr[r + 1]):
                acc -= vals[e] * x[cols[e]]
            new = acc / diag[r]
            change = max(change, abs(new - x[r]))
            size = max(size, abs(new))
            x[r] = new
        if change <= tol * size:
            return True
    return False
