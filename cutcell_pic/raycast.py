"""Crossings of the surface with grid-aligned lines: point classification and wall distances.

For a family of lines parallel to axis ``a`` through the points (u_i, v_j) of the other two
axes (u = a+1, v = a+2 mod 3), `line_crossings` lists where each line crosses the surface
and the sign of the facet normal's a-component there (+1: leaving the fluid going +a).
The fluid indicator at a point of a line is then χ_∞ + Σ_{crossings above it} sign
(a winding number), and the distance to the nearest wall along the line is read off the
sorted crossings.  A line through a projected edge or vertex is counted by exactly one of
the facets sharing it (half-open rule on the projected edges), so the count is exact.
"""

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _edge_in(w, p0, p1, q0, q1):
    """Half-open edge rule: strictly inside, or on an edge that points 'up' (or left when flat)."""
    if w > 0.0:
        return True
    if w < 0.0:
        return False
    dv = q1 - p1
    return dv > 0.0 or (dv == 0.0 and q0 < p0)


@njit(cache=True)
def _rasterize(triangles, normals, axis, cu, cv, count_only, counts, pos, sgn, fill):
    nu, nv = cu.shape[0], cv.shape[0]
    ua = (axis + 1) % 3
    va = (axis + 2) % 3
    for f in range(triangles.shape[0]):
        na = normals[f, axis]
        if na == 0.0 or not np.isfinite(na):
            continue
        p = triangles[f]
        a0, a1, az = p[0, ua], p[0, va], p[0, axis]
        if na > 0:  # counter-clockwise in the (u, v) plane
            b0, b1, bz = p[1, ua], p[1, va], p[1, axis]
            c0, c1, cz = p[2, ua], p[2, va], p[2, axis]
        else:
            b0, b1, bz = p[2, ua], p[2, va], p[2, axis]
            c0, c1, cz = p[1, ua], p[1, va], p[1, axis]
        det = (b0 - a0) * (c1 - a1) - (b1 - a1) * (c0 - a0)
        if det <= 0.0:
            continue
        i0 = np.searchsorted(cu, min(a0, b0, c0), side="left")
        i1 = np.searchsorted(cu, max(a0, b0, c0), side="right")
        j0 = np.searchsorted(cv, min(a1, b1, c1), side="left")
        j1 = np.searchsorted(cv, max(a1, b1, c1), side="right")
        s = 1.0 if na > 0 else -1.0
        for i in range(i0, i1):
            x = cu[i]
            for j in range(j0, j1):
                y = cv[j]
                w0 = (b0 - x) * (c1 - y) - (b1 - y) * (c0 - x)
                w1 = (c0 - x) * (a1 - y) - (c1 - y) * (a0 - x)
                w2 = (a0 - x) * (b1 - y) - (a1 - y) * (b0 - x)
                if not (_edge_in(w0, b0, b1, c0, c1) and _edge_in(w1, c0, c1, a0, a1)
                        and _edge_in(w2, a0, a1, b0, b1)):
                    continue
                line = i * nv + j
                if count_only:
                    counts[line] += 1
                else:
                    k = fill[line]
                    pos[k] = (w0 * az + w1 * bz + w2 * cz) / det
                    sgn[k] = s
                    fill[line] = k + 1


@njit(cache=True)
def line_crossings(triangles, normals, axis, cu, cv):
    """CSR lists of surface crossings along lines parallel to ``axis`` through (cu[i], cv[j]).

    Returns (ptr, position, sign): the crossings of line ``i * len(cv) + j`` are
    ``position[ptr[l]:ptr[l+1]]`` (sorted) with ``sign`` = sign of the normal's axis component.
    """
    n_lines = cu.shape[0] * cv.shape[0]
    counts = np.zeros(n_lines, dtype=np.int64)
    dummy = np.empty(0)
    fill = np.empty(0, dtype=np.int64)
    _rasterize(triangles, normals, axis, cu, cv, True, counts, dummy, dummy, fill)
    ptr = np.zeros(n_lines + 1, dtype=np.int64)
    for l in range(n_lines):
        ptr[l + 1] = ptr[l] + counts[l]
    pos = np.empty(ptr[n_lines])
    sgn = np.empty(ptr[n_lines])
    fill = ptr[:-1].copy()
    _rasterize(triangles, normals, axis, cu, cv, False, counts, pos, sgn, fill)
    for l in range(n_lines):
        a, b = ptr[l], ptr[l + 1]
        if b - a > 1:
            order = np.argsort(pos[a:b])
            pos[a:b] = pos[a:b][order]
            sgn[a:b] = sgn[a:b][order]
    return ptr, pos, sgn


@njit(cache=True)
def indicator_on_lines(ptr, pos, sgn, coords, fluid_at_infinity):
    """Fluid indicator (n_lines, len(coords)) at the points ``coords`` of every line."""
    n_lines = ptr.shape[0] - 1
    n = coords.shape[0]
    out = np.empty((n_lines, n))
    for l in range(n_lines):
        a, b = ptr[l], ptr[l + 1]
        acc = fluid_at_infinity
        for c in range(a, b):
            acc += sgn[c]
        c = a
        for k in range(n):  # crossings at or below coords[k] no longer lie above it
            while c < b and pos[c] <= coords[k]:
                acc -= sgn[c]
                c += 1
            out[l, k] = acc
    return out


@njit(cache=True)
def wall_fraction_on_lines(ptr, pos, coords, period):
    """Distance from each point to the first crossing towards its upper and lower neighbour.

    Returns (up, down), each (n_lines, len(coords)), as fractions of the spacing to the
    neighbouring point (1 where no crossing lies in between).  ``period`` > 0 wraps the line
    (periodic axis of length ``period``), else the ends have no neighbour beyond.
    """
    n_lines = ptr.shape[0] - 1
    n = coords.shape[0]
    up = np.ones((n_lines, n))
    down = np.ones((n_lines, n))
    for l in range(n_lines):
        a, b = ptr[l], ptr[l + 1]
        if a == b:
            continue
        for k in range(n):
            x = coords[k]
            if k + 1 < n:
                hu = coords[k + 1] - x
            elif period > 0:
                hu = coords[0] + period - x
            else:
                hu = coords[k] - coords[k - 1] if k > 0 else 1.0
            if k > 0:
                hd = x - coords[k - 1]
            elif period > 0:
                hd = x - (coords[n - 1] - period)
            else:
                hd = coords[1] - coords[0] if n > 1 else 1.0
            for c in range(a, b):
                for shift in (-period, 0.0, period):
                    if shift != 0.0 and period <= 0:
                        continue
                    d = pos[c] + shift - x
                    if d > 0 and d < hu * up[l, k]:
                        up[l, k] = d / hu
                    if d <= 0 and -d < hd * down[l, k]:
                        down[l, k] = max(-d, 0.0) / hd
    return up, down
