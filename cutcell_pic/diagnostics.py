"""Post-processing of gas fields: forces on bodies from a control-volume momentum balance.

The force the gas exerts on a solid is the momentum the gas loses to it.  For a steady
state, the momentum balance of the gas in a box ``[lo, hi]`` that encloses the solid (and no
other wall) gives that force from quantities on the box faces alone, so it needs neither the
wall shear nor the pressure on the faceted surface, which a cut-cell grid represents only
through the cut cells.
"""

from __future__ import annotations

import numpy as np

__all__ = ["control_volume_force", "drag_coefficient"]


def control_volume_force(solver, state, lo, hi, include_gravity: bool = True) -> np.ndarray:
    """Force [N] the gas exerts on the solid inside the box ``[lo, hi]``, from a steady momentum balance.

    With the momentum-flux tensor of the gas

        Π_ij = ρ u_i u_j + p δ_ij − μ (∂u_i/∂x_j + ∂u_j/∂x_i),

    the steady momentum balance of the gas inside the control surface S (the box faces, with
    outward normal n) gives the force on the enclosed solid

        F_i = −∮_S [ρ u_i (u·n) + p n_i − μ (∂u_i/∂x_j + ∂u_j/∂x_i) n_j] dA  +  ρ g_i V_gas,

    where V_gas is the gas volume inside the box; the last term (on by default, zero without
    gravity) turns the hydrostatic part of −∮ p n dA into the buoyancy −ρ g V_solid.
    The balance holds only for a steady state (∂u/∂t = 0): run the solver until the fields
    stop changing before calling this.  ε_g must be 1 on the control surface (pure gas).

    Evaluation on the MAC grid: ``lo`` and ``hi`` are snapped to the nearest grid planes.  On
    each face of the box, per grid face: the normal velocity is the face value itself; the
    tangential velocities are the means of the four nearest faces of their own staggering;
    p is the mean of the two cells; ∂u_n/∂n and the tangential derivative of u_n are central
    differences of the face values (spacing 2h); the normal derivative of a tangential
    velocity is the compact difference (spacing h) of its cell-centred means.  The cells these
    stencils touch (two layers on each side of every box face, one cell beyond its edges) must
    be all fluid, and the box must stay one cell away from non-periodic box faces of the grid
    (else `ValueError`).  A box that spans a
    periodic axis whole (e.g. the slab of a 2D run) has no control surface across that axis.

    Returns a (3,) array.
    """
    grid = solver.grid
    shape = grid.shape
    h = np.asarray(grid.spacing, dtype=float)
    periodic = np.asarray(solver.periodic, dtype=bool)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError("lo and hi must be three coordinates each")
    glo = np.asarray(grid.lo)
    i0 = np.rint((lo - glo) / h).astype(int)
    i1 = np.rint((hi - glo) / h).astype(int)
    for d in range(3):
        if i1[d] <= i0[d]:
            raise ValueError(f"control volume is empty along {'xyz'[d]} after snapping to the grid planes "
                             f"(lo={lo[d]:.6g}, hi={hi[d]:.6g}, spacing {h[d]:.4g})")
        if not periodic[d] and (i0[d] < 1 or i1[d] > shape[d] - 1):
            raise ValueError(f"control volume along {'xyz'[d]} must stay at least one cell inside the grid box "
                             f"[{grid.lo[d]:.6g}, {grid.hi[d]:.6g}] (planes {i0[d]}..{i1[d]} of 0..{shape[d]})")
        if periodic[d] and i1[d] - i0[d] > shape[d]:
            raise ValueError(f"control volume is longer than the periodic axis {'xyz'[d]}")
    _check_surface_fluid(solver, state, i0, i1)

    rho, mu = solver.rho, solver.mu
    u = state.u
    p = state.p

    def take(a, idx, stagger):
        """a[idx] with periodic wrapping; stagger is the face axis of ``a`` (None for cells)."""
        out = []
        for e in range(3):
            n = shape[e]
            q = np.asarray(idx[e])
            if periodic[e]:
                q = np.mod(q, n)  # face n is face 0 again
            else:
                top = n if e == stagger else n - 1
                if q.min() < 0 or q.max() > top:
                    raise ValueError("control volume too close to the grid box")
            out.append(q)
        return a[tuple(out)]

    force = np.zeros(3)
    for d in range(3):
        if periodic[d] and i1[d] - i0[d] == shape[d]:
            continue  # the box spans the periodic axis: its two d-faces coincide and their fluxes cancel
        t = [e for e in range(3) if e != d]
        ja = np.arange(i0[t[0]], i1[t[0]])
        jb = np.arange(i0[t[1]], i1[t[1]])
        ga, gb = np.meshgrid(ja, jb, indexing="ij")

        def at(along_d, shift=None):
            """Index triple: plane/cell ``along_d`` on axis d, tangential cells shifted by ``shift``."""
            idx = [None] * 3
            idx[d] = np.full(ga.shape, along_d)
            idx[t[0]] = ga.copy()
            idx[t[1]] = gb.copy()
            if shift is not None:
                axis, delta = shift
                idx[axis] = idx[axis] + delta
            return idx

        for plane, sign in ((i0[d], -1.0), (i1[d], 1.0)):
            un = take(u[d], at(plane), d)
            p_face = 0.5 * (take(p, at(plane - 1), None) + take(p, at(plane), None))
            dun_dn = (take(u[d], at(plane + 1), d) - take(u[d], at(plane - 1), d)) / (2.0 * h[d])
            flux = np.zeros(3)
            flux[d] = np.sum(rho * un * un + p_face - 2.0 * mu * dun_dn)
            for i in t:
                # u_i at the two cells beside the face, averaged over its own two faces (planes j, j+1 on axis i)
                cell_mean = []
                for c in (plane - 1, plane):
                    cell_mean.append(0.5 * (take(u[i], at(c), i) + take(u[i], at(c, (i, 1)), i)))
                ui = 0.5 * (cell_mean[0] + cell_mean[1])
                dui_dn = (cell_mean[1] - cell_mean[0]) / h[d]
                dun_di = (take(u[d], at(plane, (i, 1)), d) - take(u[d], at(plane, (i, -1)), d)) / (2.0 * h[i])
                flux[i] = np.sum(rho * ui * un - mu * (dui_dn + dun_di))
            force -= sign * grid.face_areas[d] * flux
    if include_gravity and np.any(solver.gravity != 0):
        box = tuple(np.mod(np.arange(i0[e], i1[e]), shape[e]) for e in range(3))
        v_gas = float(solver.cells.fluid_volume[np.ix_(*box)].sum())
        force += rho * np.asarray(solver.gravity, dtype=float) * v_gas
    return force


def _check_surface_fluid(solver, state, i0, i1):
    """Every cell within one cell of the control surface is all fluid with ε_g = 1."""
    shape = solver.grid.shape
    periodic = np.asarray(solver.periodic, dtype=bool)
    kappa = solver.cells.volume_fraction

    def cells(first, stop, e):
        r = np.arange(first, stop)
        return np.mod(r, shape[e]) if periodic[e] else np.unique(np.clip(r, 0, shape[e] - 1))

    band = np.zeros(shape, dtype=bool)
    for d in range(3):
        if periodic[d] and i1[d] - i0[d] == shape[d]:
            continue  # the two faces are one plane of the periodic grid: no control surface there
        ranges = []
        for e in range(3):
            if e == d:
                continue
            ranges.append((e, cells(i0[e] - 1, i1[e] + 1, e)))
        for plane in (i0[d], i1[d]):
            along = cells(plane - 2, plane + 2, d)
            idx = [None] * 3
            idx[d] = along
            for e, r in ranges:
                idx[e] = r
            band[np.ix_(*idx)] = True
    if np.any(kappa[band] < 1.0 - 1e-12):
        bad = np.argwhere(band & (kappa < 1.0 - 1e-12))[0]
        raise ValueError(f"the control surface must lie in the fluid, at least a cell away from any wall: cell "
                         f"{tuple(int(v) for v in bad)} next to it has volume fraction {kappa[tuple(bad)]:.4g}")
    if np.any(np.abs(state.eps_g[band] - 1.0) > 1e-12):
        raise ValueError("control_volume_force needs pure gas (ε_g = 1) on the control surface")


def drag_coefficient(force, rho: float, u_mean: float, diameter: float, depth: float):
    """Force coefficient 2F / (ρ U² D depth) (drag for the stream-wise force, lift for the cross-stream one).

    ``force`` may be a number or an array (e.g. the (3,) result of `control_volume_force`);
    ``depth`` is the span of the body inside the domain (the slab thickness in a 2D run).
    """
    return 2.0 * np.asarray(force, dtype=float) / (rho * u_mean ** 2 * diameter * depth)
