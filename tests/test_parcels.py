"""The dispersed phase: terminal velocities, no leaks through curved walls, conservative deposition,
interpolation that reproduces linear fields and never reaches through walls, bad input, seeding.

Oracles are independent of the package: Stokes' law and a scipy root of the Schiller–Naumann balance
for terminal velocities; the half-space test of a convex faceted vessel (sphere, hopper) for "inside";
the symplectic-Euler invariant for ballistic energy; qhull's clipped polyhedron volume for seeding.
The default file runs in about a minute on one core; the full no-leak run (10⁵ parcels × 10⁴ steps per
vessel) is marked slow (``pytest -m slow``).
"""

import functools
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from numba import njit
from scipy.optimize import brentq
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

import cutcell_pic as cp
from cutcell_pic.drag import DRAG_LAWS, drag_law_id, drag_per_volume
from cutcell_pic.interpolate import (counts_all_nodes, grid_coordinates, node_masks, plain_corner, plain_weight,
                                     trilinear_node, trilinear_total, wall_stencil)
from cutcell_pic.particles import ParcelError, Parcels, ParticlePhase, ParticleSettings, points_in_fluid, seed_parcels
from cutcell_pic.scene import grid_around
from cutcell_pic.stress import STRESS_MODELS, StressModel, corrected_component, sloped_case_1a
from cutcell_pic.walls import BOX_WALL, OPEN_CELL, PARCEL_ACTIVE, meets_no_wall, wall_clearance, wall_step

GEOMETRIES = Path(__file__).resolve().parent.parent / "geometries"
G = 9.81
RHO_G, MU_AIR = 1.2, 1.8e-5
NO_STRESS = StressModel("none")


def zero_gas(cells):
    grid = cells.grid
    u = [np.zeros(a.shape) for a in cells.area_fraction]
    return u, np.zeros(grid.shape), np.zeros(grid.shape), np.zeros(grid.shape + (3,))


def padded_grid(geom, shape, pad=0.05):
    lo, hi = geom.bounds
    return cp.Grid(lo - pad * (hi - lo), hi + pad * (hi - lo), shape)


def convex_signed_distance(geom, points):
    """Largest signed distance n·(x − a) of each point over the facet planes of a convex vessel
    (negative: inside).  Independent of the cut cells: only the surface's own planes."""
    normals = geom.normals
    offsets = np.einsum("ij,ij->i", normals, geom.triangles[:, 0])
    keep = np.unique(np.round(np.c_[normals, offsets], 10), axis=0, return_index=True)[1]
    return _max_plane_distance(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(normals[keep]),
                               np.ascontiguousarray(offsets[keep]))


@njit(cache=False)
def _max_plane_distance(points, normals, offsets):
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        best = -np.inf
        for f in range(normals.shape[0]):
            s = points[i, 0] * normals[f, 0] + points[i, 1] * normals[f, 1] + points[i, 2] * normals[f, 2] - offsets[f]
            if s > best:
                best = s
        out[i] = best
    return out


# ---------------------------------------------------------------------------------------------
# 1. terminal velocity of one parcel in still gas
# ---------------------------------------------------------------------------------------------

def settle(law, d, rho_p, mu, t_end, dt, rho_g=RHO_G):
    """One parcel from rest in still gas (u = 0, hydrostatic p with ∇p = ρ_g g, ε_s = 0) on a box
    periodic in z (empty geometry), falling far; returns the parcel after t_end."""
    grid = cp.Grid((0.0, 0.0, 0.0), (0.02, 0.02, 0.08), (2, 2, 8))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    phase = ParticlePhase(cells, geom, ParticleSettings(drag_law=law, stress=NO_STRESS), periodic=("z",))
    gravity = np.array([0.0, 0.0, -G])
    u, _, eps_s, v_s = zero_gas(cells)
    p = rho_g * grid.cell_center_points() @ gravity  # p = ρ_g g·x: ∇p = ρ_g g (hydrostatic)
    parcel = Parcels(np.array([[0.01, 0.01, 0.05]]), np.zeros((1, 3)), d, rho_p, 1.0)
    for _ in range(int(round(t_end / dt))):
        phase.advance(parcel, dt, u, p, eps_s, v_s, rho_g, mu, gravity)
    assert parcel.status[0] == PARCEL_ACTIVE
    np.testing.assert_array_equal(parcel.position[0, :2], [0.01, 0.01])  # straight down
    return parcel


def schiller_naumann_terminal(d, rho_p, mu, rho_g=RHO_G):
    """Root of (ρ_p − ρ_g) g = ¾ C_d ρ_g v² / d, C_d = 24/Re (1 + 0.15 Re^0.687), Re = ρ_g v d / μ."""
    def balance(v):
        re = rho_g * v * d / mu
        cd = 24.0 / re * (1.0 + 0.15 * re ** 0.687)
        return 0.75 * cd * rho_g * v * v / d - (rho_p - rho_g) * G

    return brentq(balance, 1e-9, 100.0, xtol=1e-14, rtol=1e-14)


def test_terminal_velocity_stokes_regime():
    """d = 50 µm, ρ_p = 2500 in a viscous gas (μ = 1e-3 Pa s: Re = 2e-4, where Schiller–Naumann is Stokes
    to 0.05 %): the settled speed after 30 τ_p is compared with Stokes' v_t = (ρ_p − ρ_g) g d² / (18 μ), 0.5 %.
    (In air, μ = 1.8e-5, Re = 0.6 and Schiller–Naumann falls 9 % below Stokes: that case is the next test.)"""
    d, rho_p, mu = 50e-6, 2500.0, 1e-3
    v_stokes = (rho_p - RHO_G) * G * d ** 2 / (18.0 * mu)
    tau_p = rho_p * d ** 2 / (18.0 * mu)
    parcel = settle("schiller-naumann", d, rho_p, mu, t_end=30 * tau_p, dt=tau_p / 10)
    v = -parcel.velocity[0, 2]
    assert np.abs(parcel.velocity[0, :2]).max() == 0.0
    assert v == pytest.approx(v_stokes, rel=5e-3), (v, v_stokes, v / v_stokes - 1)


@pytest.mark.parametrize("d", [50e-6, 1e-3], ids=["50um-Re0.6", "1mm-Re450"])
def test_terminal_velocity_schiller_naumann(d):
    """Air, ρ_p = 2500: the settled speed after ≥ 10 e-folding times is compared with the root (scipy brentq)
    of (ρ_p − ρ_g) g = ¾ C_d ρ_g v²/d, C_d = 24/Re (1 + 0.15 Re^0.687), within 0.5 %.  The 1 mm parcel
    falls ~50 m through the periodic box (≈ 600 wraps)."""
    rho_p = 2500.0
    v_ref = schiller_naumann_terminal(d, rho_p, MU_AIR)
    # relaxation time at terminal speed: ρ_p / β̃ = ρ_p v_t / ((ρ_p − ρ_g) g) ≈ v_t / g
    tau = rho_p * v_ref / ((rho_p - RHO_G) * G)
    parcel = settle("schiller-naumann", d, rho_p, MU_AIR, t_end=12 * tau, dt=tau / 500)
    v = -parcel.velocity[0, 2]
    assert v == pytest.approx(v_ref, rel=5e-3), (v, v_ref, v / v_ref - 1)


def test_wen_yu_in_clear_gas_is_schiller_naumann():
    """Wen–Yu at ε_g = 1 has no voidage correction: β̃ from both laws agrees to 1e-14 over Re 7e-4…2000,
    and a 1 mm parcel settling with each law ends with the same velocity to 1e-12."""
    d = 1e-3
    for slip in np.geomspace(1e-5, 30.0, 40):
        sn = drag_per_volume(drag_law_id("schiller-naumann"), 1.0, slip, d, RHO_G, MU_AIR)
        wy = drag_per_volume(drag_law_id("wen-yu"), 1.0, slip, d, RHO_G, MU_AIR)
        assert wy == pytest.approx(sn, rel=1e-14)
    v_sn = settle("schiller-naumann", d, 2500.0, MU_AIR, t_end=1.0, dt=2e-3).velocity[0, 2]
    v_wy = settle("wen-yu", d, 2500.0, MU_AIR, t_end=1.0, dt=2e-3).velocity[0, 2]
    assert v_wy == pytest.approx(v_sn, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# 2. no leak: ballistic parcels in curved vessels
# ---------------------------------------------------------------------------------------------

VESSELS = {
    # name: grid shape, seeding region (z range), initial velocity spread [m/s]
    "sphere": ((20, 20, 20), None, 0.5),
    "hopper": ((20, 20, 40), (0.0, 0.2), 0.5),  # the cone, the outlet disc, the edge and the cylinder's foot
}


def hopper_wall_part(x):
    """Which wall of the hopper a point (next to the wall) is nearest: 0 outlet disc z = 0 (r < 0.02),
    1 cone (r from 0.02 at z = 0 to 0.1 at z = 0.15), 2 cylinder r = 0.1, 3 top disc; and the distance
    to the cone–cylinder edge circle (r = 0.1, z = 0.15)."""
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    slope = np.hypot(0.15, 0.08)
    dist = np.stack([np.where(r < 0.02, np.abs(z), np.inf),
                     np.where(z < 0.15, np.abs(r - (0.02 + 0.08 * z / 0.15)) * 0.15 / slope, np.inf),
                     np.where(z >= 0.15, np.abs(r - 0.1), np.inf), np.abs(z - 0.4)])
    return dist.argmin(axis=0), np.hypot(r - 0.1, z - 0.15)


def ballistic_run(name, n_parcels, n_steps, chunk=0, n_chunks=1, seed=1, checks=10):
    """Ballistic parcels (no drag, no stress, e_n = e_t = 1) under gravity in a vessel.

    Parcels never interact here, so a run may be split into chunks (the same seeding everywhere,
    a slice of it stepped) and the chunk results added up; this is how the slow test uses several cores.
    Returns sums: energies, the symplectic-Euler invariant, leak counts, wall hits by kind.
    """
    shape, zrange, spread = VESSELS[name]
    geom = cp.load_geometry(GEOMETRIES / f"{name}.stl")
    lo, hi = geom.bounds
    grid = padded_grid(geom, shape)
    cells = cp.cut_cells(grid, geom)
    rng = np.random.default_rng(seed)
    region = (lo, hi) if zrange is None else ((lo[0], lo[1], zrange[0]), (hi[0], hi[1], zrange[1]))
    centres = grid.cell_center_points().reshape(-1, 3)
    in_region = np.all((centres >= region[0]) & (centres <= region[1]), axis=1)
    n_region = float(cells.volume_fraction.ravel()[in_region].sum())  # as seed_parcels counts cells
    parcels = seed_parcels(cells, geom, region, 0.01, 1e-4, 2500.0, parcels_per_cell=n_parcels / n_region, rng=rng)
    parcels.velocity[:] = rng.normal(0.0, spread, parcels.velocity.shape)
    n_total = len(parcels)
    h = min(grid.spacing)
    top = region[1][2]
    # the fastest a parcel can ever move: its start speed plus the fall from the seeding top to the bottom
    v_bound = np.linalg.norm(parcels.velocity, axis=1).max() + np.sqrt(2 * G * (top - lo[2]))
    dt = 0.1 * h / v_bound
    sl = slice(chunk * n_total // n_chunks, (chunk + 1) * n_total // n_chunks)
    parcels = Parcels(parcels.position[sl], parcels.velocity[sl], parcels.diameter[sl], parcels.density[sl],
                      parcels.weight[sl])
    phase = ParticlePhase(cells, geom, ParticleSettings(drag_law="none", stress=NO_STRESS, restitution_normal=1.0,
                                                        restitution_tangential=1.0))
    gravity = np.array([0.0, 0.0, -G])
    u, p, eps_s, v_s = zero_gas(cells)

    def energy():
        return float(0.5 * np.sum(parcels.velocity ** 2) + G * np.sum(parcels.position[:, 2] - lo[2]))

    def invariant():  # E + ½ Δt Σ g·v: exactly conserved by symplectic Euler in free flight
        return energy() + 0.5 * dt * float(np.sum(parcels.velocity @ gravity))

    out = dict(n=len(parcels), n_total=n_total, dt=dt, E0=energy(), I0=invariant(), outside=0, beyond_wall=0,
               max_signed=-np.inf, lost=0, put_back=0, hits=0, grazing=0, head_on=0, part_hits=np.zeros(4, int),
               edge_hits=0, E_samples=[], I_samples=[])
    for step in range(1, n_steps + 1):
        v_pre = parcels.velocity + dt * gravity
        x_old = parcels.position.copy()
        phase.advance(parcels, dt, u, p, eps_s, v_s, RHO_G, MU_AIR, gravity)
        dv = parcels.velocity - v_pre
        hit = np.flatnonzero(np.abs(dv).max(axis=1) > 1e-12 * v_bound)
        if len(hit):
            out["hits"] += len(hit)
            out["put_back"] += int(np.all(parcels.position[hit] == x_old[hit], axis=1).sum())
            # e_t = e_n = 1: Δv = −2 (v·n) n, so |Δv| / (2 |v|) = cos(angle of incidence)
            cos = np.linalg.norm(dv[hit], axis=1) / (2 * np.linalg.norm(v_pre[hit], axis=1))
            out["grazing"] += int((cos < 0.2).sum())
            out["head_on"] += int((cos > 0.95).sum())
            if name == "hopper":
                part, edge = hopper_wall_part(parcels.position[hit])
                out["part_hits"] += np.bincount(part, minlength=4)
                out["edge_hits"] += int((edge < 0.25 * h).sum())
        if step % max(1, n_steps // checks) == 0 or step == n_steps:
            out["E_samples"].append(energy())
            out["I_samples"].append(invariant())
            signed = convex_signed_distance(geom, parcels.position)
            out["max_signed"] = max(out["max_signed"], float(signed.max()))
            out["beyond_wall"] += int((signed > 1e-5 * h).sum())  # float32 STL: planes agree to ~2e-8 m
            out["outside"] += int((~points_in_fluid(cells, geom, parcels.position)).sum())
    out["lost"] = int((parcels.status != PARCEL_ACTIVE).sum())
    return out


def _ballistic_chunk(args):
    return ballistic_run(*args)


def combine_runs(runs):
    total = dict(runs[0])
    for r in runs[1:]:
        for k in ("n", "E0", "I0", "outside", "beyond_wall", "lost", "put_back", "hits", "grazing", "head_on",
                  "part_hits", "edge_hits"):
            total[k] = total[k] + r[k]
        total["E_samples"] = list(np.add(total["E_samples"], r["E_samples"]))
        total["I_samples"] = list(np.add(total["I_samples"], r["I_samples"]))
        total["max_signed"] = max(total["max_signed"], r["max_signed"])
    return total


def check_no_leak(r, name):
    drift_E = np.abs(np.asarray(r["E_samples"]) / r["E0"] - 1)
    drift_I = np.abs(np.asarray(r["I_samples"]) / r["I0"] - 1)
    print(f"\n{name}: {r['n']} parcels, dt {r['dt']:.3g} s; outside {r['outside']}, beyond the wall planes "
          f"{r['beyond_wall']} (max signed distance {r['max_signed']:.3g} m), lost {r['lost']}; energy drift "
          f"end {drift_E[-1]:.3g} max {drift_E.max():.3g}; invariant drift max {drift_I.max():.3g}; wall hits "
          f"{r['hits']} (grazing {r['grazing']}, head-on {r['head_on']}, put back {r['put_back']}), hopper parts "
          f"{r['part_hits']}, edge {r['edge_hits']}")
    assert r["n"] == r["n_total"]
    assert r["outside"] == 0 and r["beyond_wall"] == 0 and r["lost"] == 0
    # the criterion: Σ(½v² + g (z − z_min)) within 1e-3 (symplectic Euler's own O(Δt) swing,
    # ½ Δt Σ g·v, is below 7e-4 at this Δt)
    assert drift_E.max() < 1e-3
    # the walls themselves: the free-flight invariant E + ½Δt Σ g·v, kept to 1e-4 (measured ~1e-5)
    assert drift_I.max() < 1e-4
    # walls were hit at all angles
    assert r["grazing"] > 0.01 * r["hits"] and r["head_on"] > 0.01 * r["hits"]
    if name == "hopper":
        disc, cone, cylinder, _ = r["part_hits"]
        assert disc > 100 and cone > 1000 and cylinder > 100 and r["edge_hits"] > 20


@pytest.mark.parametrize("name", ["sphere", "hopper"])
def test_no_leak_ballistic(name):
    """2×10⁴ ballistic parcels, random velocities (σ = 0.5 m/s), 500 steps (Δt = 0.1 h / v_max) under gravity in
    sphere.stl and in the lower hopper.stl (cone, outlet disc, edge): every 50 steps no parcel outside the fluid
    (points_in_fluid) nor beyond any facet plane of the convex vessel (independent half-space test), none lost;
    Σ(½v² + g (z − z_min)) within 1e-3 of its start and the symplectic-Euler invariant within 1e-4; hits at
    grazing and head-on incidence, and on each part of the hopper."""
    check_no_leak(ballistic_run(name, 20_000, 500), name)


FULL_RUN = (100_000, 10_000)  # parcels, steps


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sphere", "hopper"])
def test_no_leak_ballistic_full(name):
    """The issue's run: 10⁵ ballistic parcels × 10⁴ steps in each vessel, the same checks as the default test
    (every 1000 steps).  Parcels are independent, so the run is split over the available cores."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    workers = max(1, min(len(os.sched_getaffinity(0)), 8))
    jobs = [(name, FULL_RUN[0], FULL_RUN[1], c, workers) for c in range(workers)]
    if workers == 1:
        runs = [_ballistic_chunk(jobs[0])]
    else:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            runs = list(pool.map(_ballistic_chunk, jobs))
    check_no_leak(combine_runs(runs), name)


# ---------------------------------------------------------------------------------------------
# 3. conservative deposition next to curved walls
# ---------------------------------------------------------------------------------------------

def wall_case(name, threshold):
    """Cut cells of sphere.stl or of a rotated cylinder, and a mask of a shell one cell or so deep at the wall."""
    if name == "sphere":
        geom = cp.load_geometry(GEOMETRIES / "sphere.stl")
        grid = padded_grid(geom, (16, 16, 16))

        def shell(x):
            return np.linalg.norm(x, axis=1) > 0.05 - 0.01
    else:
        mesh = trimesh.creation.cylinder(radius=0.05, height=0.2, sections=64)
        rot = Rotation.from_euler("xyz", [30.0, 20.0, 10.0], degrees=True).as_matrix()
        transform = np.eye(4)
        transform[:3, :3] = rot
        mesh.apply_transform(transform)
        geom = cp.surface_geometry(mesh.vertices, mesh.faces)
        grid = padded_grid(geom, (16, 16, 24))
        axis = rot[:, 2]

        def shell(x):
            along = x @ axis
            return (np.linalg.norm(x - np.outer(along, axis), axis=1) > 0.04) | (np.abs(along) > 0.09)
    return geom, cp.cut_cells(grid, geom, small_cell_threshold=threshold), shell


def sample_fluid(cells, geom, mask, n, rng):
    """n uniform random points of the grid box that satisfy ``mask`` and lie in the fluid (rejection;
    independent of seed_parcels)."""
    lo, hi = np.asarray(cells.grid.lo), np.asarray(cells.grid.hi)
    out, have, tried, accepted = [], 0, 0, 0
    while have < n:
        batch = lo + rng.random((4 * n, 3)) * (hi - lo)
        ok = mask(batch) & points_in_fluid(cells, geom, batch)
        out.append(batch[ok])
        have += int(ok.sum())
        tried += len(batch)
    return np.concatenate(out)[:n], have / tried * float(np.prod(hi - lo))


@functools.lru_cache(maxsize=None)
def _dense_wall_parcels(name, threshold):
    geom, cells, shell = wall_case(name, threshold)
    rng = np.random.default_rng(3)
    n = 12_000
    x, shell_volume = sample_fluid(cells, geom, shell, n, rng)
    d = 2e-4
    weight = 0.3 * shell_volume / n / (np.pi * d ** 3 / 6)  # ε_s ≈ 0.3 in the shell, ~20 parcels per cell volume
    parcels = Parcels(x, rng.normal(0.0, 1.0, x.shape), d, 2500.0, weight)
    return geom, cells, parcels


def dense_wall_parcels(name, threshold):
    """Parcels at ε_s = 0.3 in the wall shell, random velocities (σ = 1 m/s); a fresh copy per call."""
    geom, cells, p = _dense_wall_parcels(name, threshold)
    return geom, cells, Parcels(p.position.copy(), p.velocity.copy(), p.diameter, p.density, p.weight)


CASES = [("sphere", 0.5), ("sphere", 0.0), ("cylinder", 0.5), ("cylinder", 0.0)]


@pytest.mark.parametrize("name,threshold", CASES)
def test_deposit_conserves_volume(name, threshold):
    """12 000 parcels at ε_s ≈ 0.3 in a shell about a cell deep at the wall (cut cells, small cells merged or not):
    Σ_cells ε_s κV is compared with Σ V_p (1e-12 relative), ε_s is 0 in every covered cell (κ = 0),
    and no cell is left overfull: unmerged slivers (κ ~ 1e-6) receive up to ~1,500 times their
    volume, and one whose neighbour fills up passes the rest to its other neighbours (a single
    pass left one at ε_s = 1,582 in the rotated cylinder)."""
    geom, cells, parcels = dense_wall_parcels(name, threshold)
    eps_s, v_s, _, _ = ParticlePhase(cells, geom).deposit(parcels)
    total = float((eps_s * cells.fluid_volume).sum())
    assert total == pytest.approx(parcels.volume.sum(), rel=1e-12)
    assert eps_s.max() <= 1.0 + 1e-9
    assert np.all(eps_s[cells.volume_fraction == 0] == 0)
    assert np.all(v_s[cells.volume_fraction == 0] == 0)
    assert eps_s.min() >= 0


@pytest.mark.parametrize("name,threshold", [
    (n, t) for n, t in CASES])
def test_deposit_conserves_momentum(name, threshold):
    """Same parcels, random velocities (σ = 1 m/s): Σ_cells ε_s κV v_s per component is compared with Σ V_p v_p,
    to 1e-12 of Σ V_p |v_p| (the momentum sum itself nearly cancels)."""
    geom, cells, parcels = dense_wall_parcels(name, threshold)
    eps_s, v_s, _, _ = ParticlePhase(cells, geom).deposit(parcels)
    grid_momentum = ((eps_s * cells.fluid_volume)[..., None] * v_s).reshape(-1, 3).sum(axis=0)
    parcel_momentum = (parcels.volume[:, None] * parcels.velocity).sum(axis=0)
    scale = (parcels.volume[:, None] * np.abs(parcels.velocity)).sum(axis=0)
    assert np.all(np.abs(grid_momentum - parcel_momentum) <= 1e-12 * scale), (grid_momentum - parcel_momentum) / scale


@pytest.mark.parametrize("name,threshold", CASES)
def test_deposit_conserves_drag(name, threshold):
    """Same parcels with random drag coefficients β̃_p: per direction d, Σ_faces β_f V_f is compared with
    Σ_p β̃_p V_p and Σ_faces (β v_s)_f V_f with Σ_p β̃_p V_p v_p,d (1e-12; V_f the face control volumes),
    summed over the open faces only: the gas gets back all the drag the parcels feel.  (A merged group's
    drag, handed back by control volume, also went to its closed faces, which have one: 0.4 % of the
    rotated bed's vertical drag and 0.7 % of the cylinder bed's, on their floors.)"""
    geom, cells, parcels = dense_wall_parcels(name, threshold)
    parcels.drag[:] = np.random.default_rng(9).uniform(1e3, 1e5, len(parcels))
    phase = ParticlePhase(cells, geom)
    _, _, beta, beta_vs = phase.deposit(parcels)
    coef = parcels.drag * parcels.volume
    for d in range(3):
        open_face = cells.area_fraction[d] > 0
        assert float((beta[d] * phase.face_volume[d])[open_face].sum()) == pytest.approx(coef.sum(), rel=1e-12)
        scale = float((coef * np.abs(parcels.velocity[:, d])).sum())
        taken = float((beta_vs[d] * phase.face_volume[d])[open_face].sum())
        assert abs(taken - coef @ parcels.velocity[:, d]) <= 1e-12 * scale


def test_box_faces_with_given_gas_velocity_take_no_drag():
    """On a box-face wall the gas's velocity is held at zero, and at a box inlet it is the inflow's, so drag
    deposited on such a face reaches no gas momentum.  In a box with x and z walls and a y inlet (outlet on
    top), 4000 parcels at random points with random drag coefficients: along each axis, Σ β_f V_f over the
    faces whose gas momentum is solved or that let gas out (`GasSolver.active`, `outflow`) is Σ_p β̃_p V_p to
    1e-12, and so is Σ (β v_s)_f V_f.  With those faces open to the parcels (no ``closed_faces``) a parcel in a
    boundary cell, s cells from the face, put 1 − s of its drag on it, which no gas took: ½ · 2/n_d of the
    whole along x and z, ½ · 1/n_y along y (the inlet; not the outlet), to sampling noise."""
    grid = cp.Grid((0, 0, 0), (0.04, 0.06, 0.03), (4, 6, 3))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "z-", "z+")]
    gas = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO_G, viscosity=MU_AIR), gravity=(0, -G, 0),
                       boundaries=walls + [cp.Inflow("y-", velocity=0.5), cp.PressureOutlet("y+", 0.0)])
    rng = np.random.default_rng(5)
    n = 4000
    parcels = Parcels(rng.uniform(grid.lo, grid.hi, (n, 3)), rng.normal(0.0, 1.0, (n, 3)), 5e-4, 2500.0,
                      rng.uniform(1, 3, n))
    parcels.drag[:] = rng.uniform(1e3, 1e5, n)
    coef = parcels.drag * parcels.volume
    for closed_faces in (gas.closed_box_faces(), None):
        phase = ParticlePhase(cells, geom, ParticleSettings(stress=NO_STRESS), closed_faces=closed_faces)
        _, _, beta, beta_vs = phase.deposit(parcels)
        for d in range(3):
            felt = gas.active[d] | gas.outflow[d]
            taken = float((beta[d] * phase.face_volume[d])[felt].sum())
            if closed_faces is None:
                lost = 0.5 * (1 if d == 1 else 2) / grid.shape[d]
                assert 1.0 - taken / coef.sum() == pytest.approx(lost, abs=0.02), d
            else:
                assert taken == pytest.approx(coef.sum(), rel=1e-12), d
                taken_v = float((beta_vs[d] * phase.face_volume[d])[felt].sum())
                scale = float((coef * np.abs(parcels.velocity[:, d])).sum())
                assert abs(taken_v - coef @ parcels.velocity[:, d]) <= 1e-12 * scale, d


@pytest.mark.parametrize("threshold", [0.5, 0.0])
def test_merged_cells_at_box_walls_give_the_gas_all_drag(threshold):
    """A tilted cut floor that meets the box-face walls: a closed box wider than the grid in x and z, turned
    14° about z and 9° about x, so only its bottom facet cuts the grid, against x and z slip walls (outlet on
    top).  At threshold 0.5, 35 of the floor's small cells are merged into neighbours: 70 cells in groups, 18 of
    them against an x wall and 24 against a z wall.  6000 parcels at random points with random drag coefficients: per direction d,
    Σ β_f V_f over the faces whose gas momentum is solved or that let gas out is Σ_p β̃_p V_p to 1e-12.  (The
    pool of the code before the drag pool's mend lost 0.9 / 0.4 / 1.2 % along x / y / z here to the closed
    floor and wall faces.)"""
    grid = cp.Grid((0, 0, 0), (0.04, 0.06, 0.03), (8, 12, 6))
    mesh = trimesh.creation.box(extents=(0.3, 0.1, 0.3))
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("zx", [14.0, 9.0], degrees=True).as_matrix()
    transform[:3, 3] = (0.02, 0.068, 0.015)
    mesh.apply_transform(transform)
    geom = cp.surface_geometry(mesh.vertices, mesh.faces)
    cells = cp.cut_cells(grid, geom, small_cell_threshold=threshold)
    walls = [cp.Wall(face, slip=True) for face in ("x-", "x+", "y-", "z-", "z+")]
    gas = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO_G, viscosity=MU_AIR), gravity=(0, -G, 0),
                       boundaries=walls + [cp.PressureOutlet("y+", 0.0)])
    rng = np.random.default_rng(5)
    x = rng.uniform(grid.lo, grid.hi, (24_000, 3))
    x = x[points_in_fluid(cells, geom, x)][:6000]
    parcels = Parcels(x, rng.normal(0.0, 1.0, x.shape), 5e-4, 2500.0, rng.uniform(1, 3, len(x)))
    parcels.drag[:] = rng.uniform(1e3, 1e5, len(x))
    coef = parcels.drag * parcels.volume
    phase = ParticlePhase(cells, geom, ParticleSettings(stress=NO_STRESS), closed_faces=gas.closed_box_faces())
    _, _, beta, _ = phase.deposit(parcels)
    for d in range(3):
        felt = gas.active[d] | gas.outflow[d]
        assert float((beta[d] * phase.face_volume[d])[felt].sum()) == pytest.approx(coef.sum(), rel=1e-12), d


@pytest.mark.parametrize("name", ["sphere", "cylinder"])
def test_advance_reports_the_impulses_that_close_the_parcels_momentum(name):
    """`ParticlePhase.advance` reports A_coll's impulse Σ m_p (V − Ṽ) and the walls' on the parcels that stay.
    In gas at rest (u = 0, p = 0) Ṽ = (V^n + Δt g) / (1 + Δt β̃_p/ρ_p), with the β̃_p the step recorded, so
    the two close the parcels' momentum, Σ m_p (V^{n+1} − Ṽ) = A + W, per axis to round-off: with Garg's
    rules acting (the wall shell at ε_s ≈ 0.3, ε_cp = 0.25) and with no stress model, where A is 0 and the
    walls alone close it (so A takes nothing of the walls').  The walls' net impulse (reflections all round
    the vessel, mostly cancelling) and A with the rules on lie far above that round-off.  On two threads,
    whose ranges each count their own, the same impulses to round-off."""
    gravity = np.array([0.0, 0.0, -G])
    booked = {}
    garg = StressModel("garg", eps_cp=0.25)
    for stress, threads in ((garg, 1), (NO_STRESS, 1), (garg, 2)):
        geom, cells, parcels = dense_wall_parcels(name, 0.5)
        phase = ParticlePhase(cells, geom, ParticleSettings(stress=stress), threads=threads)
        u, p, _, _ = zero_gas(cells)
        eps_s, v_s, _, _ = phase.deposit(parcels)
        v_n, dt = parcels.velocity.copy(), 2e-4
        phase.advance(parcels, dt, u, p, eps_s, v_s, RHO_G, MU_AIR, gravity)
        assert (parcels.status == PARCEL_ACTIVE).all()
        v_tilde = (v_n + dt * gravity) / (1.0 + dt * parcels.drag / parcels.density)[:, None]
        balance = (parcels.mass[:, None] * (parcels.velocity - v_tilde)).sum(axis=0)
        momentum = float((parcels.mass[:, None] * np.abs(v_n)).sum())
        stress_impulse, wall_impulse = phase.impulses
        np.testing.assert_allclose(stress_impulse + wall_impulse, balance, rtol=0, atol=1e-13 * momentum)
        assert np.abs(wall_impulse).max() > 1e-5 * momentum
        if stress.name == "none":
            assert not stress_impulse.any()
        else:
            assert np.abs(stress_impulse).max() > 1e-5 * momentum
        booked[threads, stress.name] = phase.impulses
    np.testing.assert_allclose(booked[2, "garg"], booked[1, "garg"], rtol=0, atol=1e-13 * momentum)


@pytest.mark.parametrize("name,threshold", CASES)
def test_advance_deposits_what_a_full_deposit_gives(name, threshold):
    """`advance` scatters each parcel at its new position as it moves it: the fields that
    ``deposit(parcels, appended=k)`` then returns (k parcels appended since, as an inlet adds them)
    are those of a fresh ``deposit(parcels)``, bit for bit, next to the wall and in small cells."""
    geom, cells, parcels = dense_wall_parcels(name, threshold)
    phase = ParticlePhase(cells, geom, ParticleSettings(stress=StressModel("garg")))
    u, p, _, _ = zero_gas(cells)
    eps_s, v_s, _, _ = phase.deposit(parcels)
    phase.advance(parcels, 2e-4, u, p, eps_s, v_s, RHO_G, MU_AIR, (0.0, 0.0, -G))
    extra = Parcels(parcels.position[:50].copy(), -parcels.velocity[:50], parcels.diameter[:50], parcels.density[:50],
                    parcels.weight[:50])
    for field in ("position", "velocity", "diameter", "density", "weight", "status", "drag"):
        setattr(parcels, field, np.concatenate([getattr(parcels, field), getattr(extra, field)]))
    fused = phase.deposit(parcels, appended=50)
    fresh = phase.deposit(parcels)
    for a, b in zip((fused[0], fused[1], *fused[2], *fused[3]), (fresh[0], fresh[1], *fresh[2], *fresh[3])):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ParcelError, match="none is pending"):
        phase.deposit(parcels, appended=0)


@pytest.mark.parametrize("name,threshold", [("sphere", 0.5), ("cylinder", 0.0)])
def test_threads_move_each_parcel_as_one_thread_and_deposit_the_same_to_round_off(name, threshold):
    """``ParticlePhase(threads=3)``: each thread moves a contiguous range of the parcels and scatters
    them into sums of its own, added in thread order.  One advance next to the wall (Garg's rules,
    wall bounces) from the same fields: every parcel ends as on one thread, bit for bit.  The fields
    deposited before it and after it (with 50 parcels appended, as an inlet adds them) agree with
    one thread's to 1e-13 of each field's largest value, as volume (ε_s κV, ε_s κV v_s) per cell
    and as β V_f, β v_s V_f per face (the ranges' sums differ only in the order of the additions where
    the ranges meet; the fractions of the unmerged slivers, κ ~ 1e-6, would magnify that) and
    conserve volume to 1e-12."""
    geom, cells, parcels = dense_wall_parcels(name, threshold)
    eps_s, v_s, _, _ = ParticlePhase(cells, geom).deposit(parcels)
    u, p, _, _ = zero_gas(cells)
    runs = []
    for threads in (1, 3):
        geom, cells, parcels = dense_wall_parcels(name, threshold)
        phase = ParticlePhase(cells, geom, ParticleSettings(stress=StressModel("garg")), threads=threads)
        before = phase.deposit(parcels)[0] * cells.fluid_volume
        assert np.abs(before - eps_s * cells.fluid_volume).max() <= 1e-13 * before.max()
        phase.advance(parcels, 2e-4, u, p, eps_s, v_s, RHO_G, MU_AIR, (0.0, 0.0, -G))
        extra = Parcels(parcels.position[:50].copy(), -parcels.velocity[:50], parcels.diameter[:50],
                        parcels.density[:50], parcels.weight[:50])
        for field in ("position", "velocity", "diameter", "density", "weight", "status", "drag"):
            setattr(parcels, field, np.concatenate([getattr(parcels, field), getattr(extra, field)]))
        runs.append((parcels, phase.deposit(parcels, appended=50)))
    (one, fields_one), (three, fields_three) = runs
    for field in ("position", "velocity", "status", "drag"):
        np.testing.assert_array_equal(getattr(three, field), getattr(one, field))
    volumes = (cells.fluid_volume, cells.fluid_volume[..., None], *phase.face_volume, *phase.face_volume)
    for a, b, v in zip((fields_three[0], fields_three[1], *fields_three[2], *fields_three[3]),
                       (fields_one[0], fields_one[1], *fields_one[2], *fields_one[3]), volumes):
        assert np.abs((a - b) * v).max() <= 1e-13 * np.abs(b * v).max()
    assert float((fields_three[0] * cells.fluid_volume).sum()) == pytest.approx(three.volume.sum(), rel=1e-12)
    with pytest.raises(ValueError, match="threads must be"):
        ParticlePhase(cells, geom, threads=0)


def test_case_1a_acts_only_in_packs_held_by_a_wall():
    """`wall_supported_packs`, gravity along −z in a closed 8³ box: a packed column standing on the
    floor is held (with its 26-neighbours), a packed blob floating in the middle is not, nor is a
    column against the roof (gravity pulls it off)."""
    cells = cp.cut_cells(cp.Grid((0, 0, 0), (1, 1, 1), (8, 8, 8)), cp.empty_geometry())
    phase = ParticlePhase(cells, cp.empty_geometry())
    packed = np.zeros((8, 8, 8), dtype=bool)
    packed[1, 1, 0:3] = True  # on the floor
    packed[5:7, 5:7, 3:5] = True  # floating
    packed[1, 6, 6:8] = True  # under the roof
    held = phase.wall_supported_packs(packed, (0.0, 0.0, -9.81))
    expected = np.zeros_like(packed)
    expected[0:3, 0:3, 0:4] = True  # the floor column and its 26-neighbours
    np.testing.assert_array_equal(held, expected)
    flipped = phase.wall_supported_packs(packed, (0.0, 0.0, 9.81))  # now the roof holds its column
    assert flipped[1, 6, 7] and flipped[1, 6, 5] and not flipped[1, 1, 0] and not flipped[5, 5, 3]


def test_a_pack_on_the_hoppers_cone_is_held_along_the_cones_normal_and_none_over_its_outlet():
    """`ParticlePhase.wall_supported_packs` on geometries/hopper.stl (cone half-angle 28°, a 4 cm
    outlet disc at z = 0; 1 cm cells), every fluid cell packed: the cells the outlet cuts and the
    packed cells above them up to the first seat are neither held nor marked beside a held one,
    and every other fluid cell is held; with the outlet taken as a wall instead, the whole pack is.
    In the cells the cone cuts, case 1a acts along the cone's unit normal (`ParticlePhase._seat_cells`:
    out of the fluid, its component along g sin 28° = 0.469 for the smooth cone, its horizontal
    part pointing away from the axis), elsewhere along g.  In a closed box the floor holds its
    packs along g (no slope), as before these rules."""
    geom = cp.load_geometry(GEOMETRIES / "hopper.stl")
    outlet = cp.select_facets(geom, plane=((0, 0, 0), (0, 0, -1)))
    grid = grid_around(*geom.bounds, 0.01, on_planes=(False, False, True), offset=0.5)  # as examples/hopper.py
    cells = cp.cut_cells(grid, geom)
    phase = ParticlePhase(cells, geom, ParticleSettings(outlet_facets=outlet))
    fluid = cells.volume_fraction > 0
    held = phase.wall_supported_packs(fluid, (0.0, 0.0, -G))
    seats = phase._seat_cells((0.0, 0.0, -G))  # with g along −z its arrays are in the grid's own order
    over = phase.outlet_cell.copy()
    for k in range(1, grid.shape[2]):
        over[:, :, k] |= fluid[:, :, k] & ~seats.seat_moved[:, :, k] & over[:, :, k - 1]
    assert (over & fluid).sum() > 10 * phase.outlet_cell.sum() > 0
    assert (over & seats.seat_moved).sum() == 0 < (seats.seat_moved[:, :, 1:] & over[:, :, :-1]).sum()
    np.testing.assert_array_equal(held & fluid, fluid & ~over)
    sloped = seats.sloped
    cone = (cells.wall_area > 0) & (cells.wall_normal[..., 2] < -0.4) & ~phase.outlet_cell
    np.testing.assert_array_equal(sloped, cone)
    np.testing.assert_array_equal(np.linalg.norm(seats.slope, axis=-1) > 0, sloped)
    np.testing.assert_allclose(np.linalg.norm(seats.slope[sloped], axis=-1), 1.0, rtol=1e-12)
    radial = np.einsum("ij,ij->i", seats.slope[sloped][:, :2], grid.cell_center_points()[sloped][:, :2])
    assert sloped.sum() > 100 and (radial > 0).all()
    np.testing.assert_allclose(-seats.slope[sloped][:, 2], np.sin(np.radians(28.0)), atol=0.02)
    closed = ParticlePhase(cells, geom, ParticleSettings())
    np.testing.assert_array_equal(closed.wall_supported_packs(fluid, (0.0, 0.0, -G)) & fluid, fluid)
    box = cp.cut_cells(cp.Grid((0, 0, 0), (1, 1, 1), (4, 4, 4)), cp.empty_geometry())
    phase = ParticlePhase(box, cp.empty_geometry())
    assert phase.wall_supported_packs(np.ones((4, 4, 4), bool), (0.0, 0.0, -G)).all()
    assert phase._seat_cells((0.0, 0.0, -G)).sloped is None


def test_case_1a_on_a_slope_rebounds_along_the_seats_normal_and_keeps_the_slide():
    """`sloped_case_1a`: on a floor (n = −z) it is case 1a as `corrected_component` applies it along g,
    u_z = −e1 u_z, the other components kept; on the hopper's cone (n 28° below the horizontal) a
    parcel falling into denser packing keeps its slide along the cone and leaves the wall at e1 of
    the speed it came with; moving away from the seat, or where the packing is not denser towards
    it, or with case 1a off, nothing changes."""
    garg = StressModel("garg", e1=0.3, e2=0.5).parameters()
    v, grad_chi = np.array([0.1, -0.2, -0.5]), np.array([3.0, 1.0, -40.0])  # χ rises downwards
    floor = sloped_case_1a(garg, *v, *grad_chi, 0.0, 0.0, -1.0)
    u_z = corrected_component(garg, v[2], 0.0, 0.0, grad_chi[2], -G, 0.0, True, False)
    assert floor[:2] == (v[0], v[1]) and floor[2] == pytest.approx(u_z, rel=1e-15) and u_z == pytest.approx(0.15)
    a = np.radians(28.0)
    n = np.array([np.cos(a), 0.0, -np.sin(a)])
    for v in (np.array([0.0, 0.0, -1.0]), np.array([0.3, 0.2, -0.4])):
        after = np.array(sloped_case_1a(garg, *v, *grad_chi, *n))
        assert after @ n == pytest.approx(-0.3 * (v @ n), rel=1e-13)
        np.testing.assert_allclose(after - (after @ n) * n, v - (v @ n) * n, rtol=0, atol=1e-15)
    for v, grad, params in (([-0.3, 0.0, 0.4], grad_chi, garg), ([0.0, 0.0, -1.0], -grad_chi, garg),
                            ([0.0, 0.0, -1.0], grad_chi, StressModel("garg", case_1a=False).parameters())):
        assert sloped_case_1a(params, *v, *grad, *n) == tuple(v)


def test_eps_max_rebounds_parcels_moving_into_denser_packing_in_any_pack():
    """Garg's rules in a free pack (no wall holds it: no gravity) whose packing grows along +z (ε_s
    = 0.62 … 0.68), the parcels moving with the pack's mean velocity: one moving up, into denser
    packing, is only slowed down (u = e2 u = 0.05) — nothing stops the pack filling; with eps_max
    = 0.64 it rebounds off the cell at 0.66 (u = −e1 · 0.05), but not in the cell at 0.62, and a
    parcel moving down, out of the pack, keeps its velocity either way."""
    cells = cp.cut_cells(cp.Grid((0, 0, 0), (1, 1, 1), (4, 4, 4)), cp.empty_geometry())
    eps_s = np.broadcast_to(0.62 + 0.02 * np.arange(4), (4, 4, 4)).copy()
    start = np.array([[0.375, 0.375, 0.625], [0.375, 0.375, 0.125], [0.625, 0.625, 0.625]])  # z-cells 2, 0, 2
    velocity = np.array([[0, 0, 0.1], [0, 0, 0.1], [0, 0, -0.1]])
    gas = [np.zeros(a.shape) for a in cells.area_fraction]

    def step(eps_max):
        phase = ParticlePhase(cells, cp.empty_geometry(), ParticleSettings(
            drag_law="none", stress=StressModel("garg", e1=0.3, e2=0.5, eps_max=eps_max)))
        parcels = Parcels(start.copy(), velocity.copy(), 1e-3, 2500.0, 1.0)
        v_s = np.zeros((4, 4, 4, 3))
        v_s[..., 2] = 0.1
        v_s[2:, 2:, :, 2] = -0.1  # the third parcel's neighbourhood moves down with it
        phase.advance(parcels, 1e-4, gas, np.zeros((4, 4, 4)), eps_s, v_s, 1.2, 1.8e-5, (0.0, 0.0, 0.0))
        return parcels.velocity[:, 2]

    np.testing.assert_allclose(step(None), [0.05, 0.05, -0.1], rtol=1e-12)
    np.testing.assert_allclose(step(0.64), [-0.015, 0.05, -0.1], rtol=1e-12)
    with pytest.raises(ValueError, match="eps_max"):
        StressModel("garg", eps_cp=0.6, eps_max=0.6)


def test_merged_sliver_cells_get_their_groups_drag():
    """A wall 0.02 cells past a grid plane leaves a layer of slivers (κ = 0.02) merged into the layer
    below.  Parcels fill only x < 5h, so none of their weights reach the slivers' y-faces: the gas
    there would see no drag (and race the bed's gas).  Pooled over the merged groups, each sliver
    y-face carries exactly the β of the y-face beside it in its target's cell (1e-12), and the
    total is still Σ β̃_p V_p (1e-12)."""
    n, h = 8, 1e-3
    box = trimesh.creation.box(extents=(6.02 * h, 2 * n * h, 2 * n * h))
    box.apply_translation((3.01 * h, 0.5 * n * h, 0.5 * n * h))
    geom = cp.surface_geometry(box.vertices, box.faces)
    cells = cp.cut_cells(cp.Grid((0, 0, 0), (n * h,) * 3, (n, n, n)), geom)
    assert cells.volume_fraction[6, 3, 3] == pytest.approx(0.02, rel=1e-9)
    rng = np.random.default_rng(4)
    pos = rng.uniform((0.2 * h, 0.2 * h, 0.2 * h), (5 * h, (n - 0.2) * h, (n - 0.2) * h), (4000, 3))
    parcels = Parcels(pos, np.zeros((4000, 3)), 1e-4, 2500.0, 1.0)
    parcels.drag[:] = rng.uniform(1e3, 1e5, len(parcels))
    phase = ParticlePhase(cells, geom)
    _, _, beta, _ = phase.deposit(parcels)
    sliver, beside = beta[1][6, 2:-2, 2:-2], beta[1][5, 2:-2, 2:-2]
    assert beside.min() > 0  # (so the equality below is not 0 = 0)
    np.testing.assert_allclose(sliver, beside, rtol=1e-12)
    assert float((beta[1] * phase.face_volume[1]).sum()) == pytest.approx((parcels.drag * parcels.volume).sum(), rel=1e-12)


# ---------------------------------------------------------------------------------------------
# 4. interpolation weights
# ---------------------------------------------------------------------------------------------

def lattice_nodes(grid, lattice):
    """(sx, sy, sz, 3) positions of a lattice's nodes: cell centres (-1) or the d-faces (0, 1, 2)."""
    axes = [grid.node_coordinates(d) if d == lattice else grid.cell_centers(d) for d in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


class Weights:
    """The interpolation weights the parcel kernels use, one lattice at a time: `wall_stencil` (the
    path of cells next to walls, which checks every node) and `plain` (the eight trilinear nodes of
    interior cells)."""

    def __init__(self, cells):
        self.cells = cells
        grid = cells.grid
        self.lo, self.inv_h, self.shape = np.asarray(grid.lo), 1.0 / np.asarray(grid.spacing), np.asarray(grid.shape)
        self.nodes = node_masks(cells.volume_fraction, *cells.area_fraction)
        self.idx, self.w, self.m = np.empty(32, dtype=np.int64), np.empty(32), np.empty(4, dtype=np.int64)

    def __call__(self, x, lattice):
        s0, s1, s2, ci, cj, ck = grid_coordinates(x[0], x[1], x[2], self.lo, self.inv_h, self.shape)
        wall_stencil(s0, s1, s2, ci, cj, ck, self.shape, self.nodes, self.idx, self.w, self.m)
        row = lattice + 1  # row 0: cell centres, 1 + d: the d-faces
        nodes = slice(8 * row, 8 * row + self.m[row])
        return self.idx[nodes].copy(), self.w[nodes].copy()

    def plain(self, x, lattice, renormalize=False):
        s0, s1, s2, _, _, _ = grid_coordinates(x[0], x[1], x[2], self.lo, self.inv_h, self.shape)
        corner = plain_corner(s0, s1, s2, lattice, self.shape, renormalize)
        inv_total = 1.0 / trilinear_total(*corner[3:6]) if renormalize else 1.0
        nodes = [trilinear_node(q, *corner) for q in range(8)]
        return np.array([n for n, _ in nodes]), np.array([plain_weight(wq, inv_total, renormalize) for _, wq in nodes])

    def counts_all(self, x):
        s0, s1, s2, ci, cj, ck = grid_coordinates(x[0], x[1], x[2], self.lo, self.inv_h, self.shape)
        return counts_all_nodes(s0, s1, s2, ci, cj, ck, (*self.shape,), self.nodes)


@functools.lru_cache(maxsize=None)
def sphere_cells(n=16, threshold=0.5):
    geom = cp.load_geometry(GEOMETRIES / "sphere.stl")
    return geom, cp.cut_cells(padded_grid(geom, (n, n, n)), geom, small_cell_threshold=threshold)


def test_interpolation_is_exact_for_linear_fields_in_regular_regions():
    """Linear fields f = a + b·x set on each lattice (cell centres; the x-, y-, z-faces, i.e. u_gas[d] at face
    positions): at 500 random points whose 3×3×3 block is all regular, the gathered value is compared with
    a + b·x (1e-12 of |a| + |b||x|), with all eight nodes counted."""
    geom, cells = sphere_cells()
    grid = cells.grid
    weights = Weights(cells)
    rng = np.random.default_rng(11)
    regular = cells.volume_fraction == 1.0
    inner = np.zeros_like(regular)
    inner[1:-1, 1:-1, 1:-1] = np.all([np.roll(regular, (a, b, c), axis=(0, 1, 2)) for a in (-1, 0, 1)
                                      for b in (-1, 0, 1) for c in (-1, 0, 1)], axis=0)[1:-1, 1:-1, 1:-1]
    cand = np.argwhere(inner)
    assert len(cand) > 50
    pick = cand[rng.integers(0, len(cand), 500)]
    points = np.asarray(grid.lo) + (pick + rng.random((500, 3))) * np.asarray(grid.spacing)
    for lattice in (-1, 0, 1, 2):
        a, b = rng.normal(size=1)[0], rng.normal(size=3) * 30.0
        field = lattice_nodes(grid, lattice) @ b + a
        flat = field.ravel()
        for x in points:
            idx, w = weights(x, lattice)
            assert len(idx) == 8
            scale = abs(a) + np.abs(b) @ np.abs(x)
            assert abs(w @ flat[idx] - (a + b @ x)) <= 1e-12 * scale
            pidx, pw = weights.plain(x, lattice)  # the path the kernels take in interior cells: same nodes, weights
            order, porder = np.argsort(idx), np.argsort(pidx)
            np.testing.assert_array_equal(idx[order], pidx[porder])
            np.testing.assert_allclose(w[order], pw[porder], rtol=0, atol=1e-15)


@pytest.mark.parametrize("threshold", [0.0, 0.5])
def test_weights_next_to_a_curved_wall_are_a_partition_of_unity(threshold):
    """Random fluid points within 1.5 cells of the sphere's wall: on every lattice the weights are ≥ 0, sum to
    one (1e-14), at least one node counts, and every node holds fluid (κ > 0 or open area > 0)."""
    geom, cells = sphere_cells(16, threshold)
    weights = Weights(cells)
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.05, 0.05, (6000, 3))
    x = x[np.linalg.norm(x, axis=1) > 0.05 - 1.5 * cells.grid.spacing[0]]
    x = x[points_in_fluid(cells, geom, x)]
    assert len(x) > 1000
    for point in x:
        for lattice in (-1, 0, 1, 2):
            idx, w = weights(point, lattice)
            assert len(idx) >= 1
            assert np.all(w >= 0) and abs(w.sum() - 1.0) <= 1e-14
            holder = cells.volume_fraction if lattice < 0 else cells.area_fraction[lattice]
            assert np.all(holder.ravel()[idx] > 0)


def test_renormalized_plain_weights_are_the_wall_stencil_where_all_nodes_count():
    """Random fluid points within 1.5 cells of the sphere's wall where `counts_all_nodes` holds (the kernels
    take the plain path there): `wall_stencil` lists the same eight nodes with the same weights, bit for bit,
    as the plain trilinear weights renormalized by their sum; and the test holds for a good share of the
    points (the cells facing away from the wall)."""
    geom, cells = sphere_cells(16, 0.5)
    weights = Weights(cells)
    rng = np.random.default_rng(8)
    x = rng.uniform(-0.05, 0.05, (4000, 3))
    x = x[np.linalg.norm(x, axis=1) > 0.05 - 1.5 * cells.grid.spacing[0]]
    x = x[points_in_fluid(cells, geom, x)]
    plain = [point for point in x if weights.counts_all(point)]
    assert 0.1 * len(x) < len(plain) < 0.9 * len(x)
    for point in plain:
        for lattice in (-1, 0, 1, 2):
            idx, w = weights(point, lattice)
            pidx, pw = weights.plain(point, lattice, renormalize=True)
            keep = pw > 0  # the stencil skips nodes of weight zero
            np.testing.assert_array_equal(idx, pidx[keep])
            np.testing.assert_array_equal(w, pw[keep])


def test_a_step_inside_an_open_cell_next_to_a_wall_is_left_alone():
    """Steps that start and end in one cell listing no facet (`wall_clearance` ≥ OPEN_CELL) but next to the
    hopper's wall, which `meets_no_wall` lets skip the wall tests: `wall_step` would leave their end point
    and velocity exactly as they are."""
    geom = cp.load_geometry(GEOMETRIES / "hopper.stl")
    cells = cp.cut_cells(padded_grid(geom, (16, 16, 24)), geom)
    grid = cells.grid
    lo, hi, h = (tuple(float(v) for v in a) for a in (grid.lo, grid.hi, grid.spacing))
    clearance = wall_clearance(cells.facet_ptr, cells.volume_fraction)
    near = np.argwhere(clearance == OPEN_CELL)  # open cells whose block meets a wall
    assert len(near) > 50
    rng = np.random.default_rng(3)
    pick = near[rng.integers(0, len(near), 2000)]
    start = np.asarray(grid.lo) + (pick + rng.uniform(0.01, 0.99, (2000, 3))) * np.asarray(grid.spacing)
    end = np.asarray(grid.lo) + (pick + rng.uniform(0.01, 0.99, (2000, 3))) * np.asarray(grid.spacing)
    kinds = ((BOX_WALL, BOX_WALL),) * 3
    velocity = rng.normal(size=(2000, 3))
    reflected = velocity.copy()
    position, status = end.copy(), np.zeros(2000, dtype=np.int64)
    for n in range(2000):
        p, q = tuple(start[n]), tuple(end[n])
        assert meets_no_wall(clearance[tuple(pick[n])], True, p, q, h, lo, hi)
        wall_step(n, p, position, reflected, status, geom.triangles, geom.normals,
                  np.zeros(geom.n_facets, dtype=np.bool_), cells.facet_ptr, cells.facet_index, cells.volume_fraction,
                  lo, hi, h, kinds, 0.9, 1.0)
    np.testing.assert_array_equal(position, end)
    np.testing.assert_array_equal(reflected, velocity)
    assert not status.any()


def plate_cells(z0, thickness=0.002):
    """A thin plate obstacle z0 ± thickness/2 reaching past the grid in x and y: it splits the fluid in two."""
    plate = trimesh.creation.box(bounds=[[-0.01, -0.01, z0 - thickness / 2], [0.05, 0.05, z0 + thickness / 2]])
    geom = cp.surface_geometry(plate.vertices, plate.faces, fluid="outside", name="plate")
    return geom, cp.cut_cells(cp.Grid((0, 0, 0), (0.04, 0.04, 0.04), (4, 4, 4)), geom, small_cell_threshold=0.0)


def node_z(grid, lattice, idx):
    return lattice_nodes(grid, lattice).reshape(-1, 3)[idx, 2]


def weights_across_plate(z0, thickness=0.002, n=600):
    geom, cells = plate_cells(z0, thickness)
    weights = Weights(cells)
    rng = np.random.default_rng(2)
    across = 0
    for side in (-1, 1):
        pts = rng.uniform(0.0, 0.04, (n, 3))
        pts[:, 2] = z0 + side * (thickness / 2 + rng.uniform(1e-6, 0.015, n))
        pts = pts[(pts[:, 2] > 0) & (pts[:, 2] < 0.04)]
        for x in pts:
            for lattice in (-1, 0, 1, 2):
                idx, w = weights(x, lattice)
                assert np.all(w >= 0) and abs(w.sum() - 1.0) <= 1e-14
                zn = node_z(cells.grid, lattice, idx)
                # a node on the plate's other side (face nodes in the plate's own plane are closed)
                across += int(np.any(side * (zn - z0) < 0))
    return across


def test_points_in_fluid_next_to_a_thin_plate():
    """Points 0.05–5 mm below and above a 2 mm plate inside the cell layer 10–20 mm are compared with the truth
    (in the fluid: |z − z0| > thickness/2), and points inside the plate must be outside."""
    geom, cells = plate_cells(0.015)
    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 0.04, (400, 3))
    x[:200, 2] = 0.015 + rng.choice([-1, 1], 200) * rng.uniform(0.00105, 0.006, 200)
    x[200:, 2] = 0.015 + rng.uniform(-0.00095, 0.00095, 200)
    inside = points_in_fluid(cells, geom, x)
    assert not inside[200:].any()
    assert inside[:200].all(), f"{(~inside[:200]).sum()} of 200 fluid points next to the plate called outside"


def test_weights_never_reach_across_a_thin_plate():
    """A 2 mm plate (h = 10 mm) straddling the grid plane z = 20 mm: for points on either side (up to 1.5 cells
    from it), on every lattice no node on the other side gets weight (the nodes' z is compared with the plate)."""
    assert weights_across_plate(0.02) == 0


@pytest.mark.xfail(strict=True, reason=(
    "weakness: a thin plate inside one cell layer (cells cut by two wall sheets) joins both sides in one cell, "
    "and reach_masks treats that cell as one node: points below the plate get weight from cells above it"))
def test_weights_never_reach_across_a_thin_plate_inside_a_cell():
    """The same 2 mm plate at z = 15 mm, inside the cell layer 10–20 mm (16 cells cut by two sheets): no weight
    may cross it either."""
    assert weights_across_plate(0.015) == 0


def uniform_pressure_push(cells, geom, points, periodic=()):
    """Velocity after one step from rest of parcels at ``points`` with no drag, no gravity and p = p0 + b·x:
    returned divided by the expected −Δt b / ρ_p (1 where the interpolated ∇p is exact)."""
    phase = ParticlePhase(cells, geom, ParticleSettings(drag_law="none", stress=NO_STRESS), periodic=periodic)
    b = np.array([30.0, -20.0, 100.0])
    u, _, eps_s, v_s = zero_gas(cells)
    p = 5.0 + cells.grid.cell_center_points() @ b
    parcels = Parcels(points, np.zeros_like(points), 1e-4, 1000.0, 1.0)
    dt = 1e-3
    phase.advance(parcels, dt, u, p, eps_s, v_s, RHO_G, MU_AIR, (0.0, 0.0, 0.0))
    return parcels.velocity / (-dt * b / 1000.0)


def test_uniform_pressure_gradient_next_to_curved_walls():
    """A linear pressure p = p0 + b·x: after one step from rest with no drag and no gravity, every parcel in the
    sphere (2000 random fluid points, cut cells included) has Δv = −Δt b / ρ_p to 1e-12: the face gradients are
    b on every open face and the weights renormalize."""
    geom, cells = sphere_cells()
    rng = np.random.default_rng(8)
    x = rng.uniform(-0.05, 0.05, (4000, 3))
    x = x[points_in_fluid(cells, geom, x)][:2000]
    ratio = uniform_pressure_push(cells, geom, x)
    np.testing.assert_allclose(ratio, 1.0, rtol=0, atol=1e-12)


def test_uniform_pressure_gradient_next_to_box_walls():
    """The same uniform push in a plain box (empty geometry, box walls): parcels at 1/20 and 1/4 cell from the
    floor and the top, and in the middle, get Δv = −Δt b / ρ_p to 1e-12 (a box face takes the pressure gradient
    of its neighbour face; before that fix they felt only distance/h of it)."""
    grid = cp.Grid((0, 0, 0), (0.04, 0.04, 0.08), (4, 4, 8))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    z = np.array([0.0005, 0.0025, 0.04, 0.0775, 0.0795])
    x = np.c_[np.full(5, 0.02), np.full(5, 0.02), z]
    np.testing.assert_allclose(uniform_pressure_push(cells, geom, x), 1.0, rtol=0, atol=1e-12)


def test_packing_rules_on_a_periodic_axis_warn():
    """Garg's rules (and exa-garg's) on a periodic axis warn: ε_s and v_s stop at the wrap plane while ∂χ wraps
    (the uniform bed with z periodic overfilled a cell there); the push-only and stress-free models do not."""
    grid = cp.Grid((0, 0, 0), (0.04, 0.04, 0.08), (4, 4, 8))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    for name in ("garg", "exa-garg"):
        with pytest.warns(UserWarning, match="periodic axes"):
            ParticlePhase(cells, geom, ParticleSettings(stress=StressModel(name)), periodic=("z",))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ParticlePhase(cells, geom, ParticleSettings(stress=StressModel("snider")), periodic=("z",))
        ParticlePhase(cells, geom, ParticleSettings(stress=StressModel("garg")))


def test_periodic_pressure_gradient_takes_the_wrap_face():
    """Periodic z, p = A sin(2πz/L + 0.7) on 8 cells, no drag, no gravity: one step from rest, Δv_z of parcels
    near the wrap plane and mid-box is compared (1e-12) with −Δt/ρ_p times the linear interpolation between cell
    centres of the cells' mean face difference G_k = ½ (g_k + g_{k+1}), g_k = (p_k − p_{k−1})/h, the wrap face
    taking (p_0 − p_{n−1})/h.  The cell lattice clamps at the box also on a periodic axis (as ε_s and v_s are
    deposited and read): within half a cell of the wrap plane a parcel reads its own cell's G — a limit of
    the cell-centred ∇p (the face lattice interpolated across the wrap face); no scene is periodic.  The
    phase makes G_0 ≠ G_7, so a wrapped interpolation would fail here."""
    grid = cp.Grid((0, 0, 0), (0.04, 0.04, 0.08), (4, 4, 8))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    phase = ParticlePhase(cells, geom, ParticleSettings(drag_law="none", stress=NO_STRESS), periodic=("z",))
    h, length, dt, rho_p = 0.01, 0.08, 1e-3, 1000.0
    zc = grid.cell_center_points()[..., 2]
    p = 100.0 * np.sin(2 * np.pi * zc / length + 0.7)
    pz = p[0, 0, :]
    wrap = (pz[0] - pz[-1]) / h
    face_grad = np.r_[wrap, np.diff(pz) / h, wrap]  # z-faces 0 … n
    cell_grad = 0.5 * (face_grad[:-1] + face_grad[1:])
    z = np.array([0.0005, 0.0025, 0.04, 0.0775, 0.0795])
    parcels = Parcels(np.c_[np.full(5, 0.02), np.full(5, 0.02), z], np.zeros((5, 3)), 1e-4, rho_p, 1.0)
    u, _, eps_s, v_s = zero_gas(cells)
    phase.advance(parcels, dt, u, p, eps_s, v_s, RHO_G, MU_AIR, (0.0, 0.0, 0.0))
    expected = -dt / rho_p * np.interp(z / h - 0.5, np.arange(8), cell_grad)  # np.interp clamps at the ends
    assert abs(cell_grad[0] - cell_grad[-1]) > 0.1 * np.abs(cell_grad).max()
    np.testing.assert_allclose(parcels.velocity[:, 2], expected, rtol=1e-12, atol=0)


def test_pressure_force_on_the_parcels_is_the_gas_s_reaction_face_by_face():
    """The gas's momentum on a d-face takes −ε_g,f ∂p/∂x_d V_f with ε_g,f the κ-weighted mean of its two
    cells (`GasSolver._face_eps`), so Δp carries Σ_f (1 − ε_g,f) ∂p/∂x_d V_f of solids; the parcels must feel
    that same force, Σ_p V_p ∇p(x_p).  In a box periodic on every axis (no box faces), 3000 parcels at random
    points with random weights and a random pressure field: one step from rest, no drag, no gravity, no
    stress, Σ_p m_p Δv_p / Δt = −Σ_f ε_s,f g_f V_f per axis to 1e-10 relative (sums of 3000 terms of either
    sign; x came out 7e-13 apart).  (Read on the face lattice, ∇p
    weighs each face with the parcels' face deposit instead: x took −1.0e-5 N against the gas's −4.0e-6 N.)"""
    grid = cp.Grid((0, 0, 0), (0.04, 0.06, 0.05), (4, 6, 5))
    geom = cp.empty_geometry()
    cells = cp.cut_cells(grid, geom)
    periodic = ("x", "y", "z")
    phase = ParticlePhase(cells, geom, ParticleSettings(drag_law="none", stress=NO_STRESS), periodic=periodic)
    gas = cp.GasSolver(cells, geom, cp.GasProperties(density=RHO_G, viscosity=MU_AIR), gravity=(0, 0, 0),
                       periodic=periodic)
    rng = np.random.default_rng(11)
    n = 3000
    parcels = Parcels(rng.uniform(grid.lo, grid.hi, (n, 3)), np.zeros((n, 3)), 5e-4, 1000.0, rng.uniform(1, 3, n))
    p = rng.normal(0.0, 50.0, grid.shape)
    eps_s = phase.deposit(parcels)[0]
    u, _, _, v_s = zero_gas(cells)
    dt = 1e-3
    phase.advance(parcels, dt, u, p, eps_s, v_s, RHO_G, MU_AIR, (0.0, 0.0, 0.0))
    parcel_side = parcels.mass @ parcels.velocity / dt
    eps_face = gas._face_eps(1.0 - eps_s)
    for d in range(3):
        face_grad = (p - np.roll(p, 1, axis=d)) / grid.spacing[d]
        face_grad = np.concatenate([face_grad, np.take(face_grad, [0], axis=d)], axis=d)  # face n is face 0
        gas_side = -np.sum((1.0 - eps_face[d]) * face_grad * cells.face_volume(d))
        assert parcel_side[d] == pytest.approx(gas_side, rel=1e-10), d


# ---------------------------------------------------------------------------------------------
# 5. bad input
# ---------------------------------------------------------------------------------------------

def test_seeding_where_there_is_no_fluid_is_refused():
    """A seeding box in the grid's corner outside the sphere, and one outside the grid: ParcelError naming the
    region's lack of fluid."""
    geom, cells = sphere_cells(8)
    lo = np.asarray(cells.grid.lo)
    for region in ((lo, lo + 0.01), (lo - 1.0, lo - 0.5)):
        with pytest.raises(ParcelError, match="no fluid"):
            seed_parcels(cells, geom, region, 0.1, 1e-4, 2500.0, parcels_per_cell=5, rng=0)
    with pytest.raises(ParcelError, match="no fluid"):
        seed_parcels(cells, geom, lambda x: np.linalg.norm(x, axis=1) > 0.06, 0.1, 1e-4, 2500.0,
                     parcels_per_cell=5, rng=0)


def test_weight_below_one_is_refused():
    """Parcels(weight=0.5) and seed_parcels with more parcels per cell than real particles (ε_s = 0.01, d = 1 mm
    in 13.75 mm cells: ~25 particles per cell, 100 parcels per cell asked) and with weight=0.5: ParcelError
    naming the weight."""
    with pytest.raises(ParcelError, match="weight"):
        Parcels(np.zeros((2, 3)), np.zeros((2, 3)), 1e-4, 2500.0, 0.5)
    with pytest.raises(ParcelError, match="weight"):
        Parcels(np.zeros((2, 3)), np.zeros((2, 3)), 1e-4, 2500.0, np.array([2.0, 0.99]))
    geom, cells = sphere_cells(8)
    lo, hi = geom.bounds
    with pytest.raises(ParcelError, match="weight"):
        seed_parcels(cells, geom, (lo, hi), 0.01, 1e-3, 2500.0, parcels_per_cell=100, rng=0)
    with pytest.raises(ParcelError, match="weight"):
        seed_parcels(cells, geom, (lo, hi), 0.01, 1e-3, 2500.0, weight=0.5, rng=0)


def test_seeding_a_coarse_grid_with_tiny_cut_cells():
    """The whole sphere on an 8³ grid (48 cut cells with κ < 1e-3) at 10 parcels per cell (weight ≈ 2.5): seeding
    succeeds, every parcel in the fluid, and the solids volume is ε_s × the sphere's volume within 1 %."""
    geom, cells = sphere_cells(8)
    lo, hi = geom.bounds
    parcels = seed_parcels(cells, geom, (lo, hi), 0.01, 1e-3, 2500.0, parcels_per_cell=10, rng=0)
    assert parcels.weight.min() >= 1.0
    assert points_in_fluid(cells, geom, parcels.position).all()
    assert parcels.volume.sum() == pytest.approx(0.01 * geom.enclosed_fluid_volume, rel=1e-2)


def test_solids_fraction_above_close_packing_is_refused():
    """ε_s = 0.7 above ε_cp = 0.64 (and above a given ε_cp = 0.6), and ε_s ≤ 0: ParcelError."""
    geom, cells = sphere_cells(8)
    lo, hi = geom.bounds
    for frac, eps_cp in ((0.7, 0.64), (0.61, 0.6), (0.0, 0.64), (-0.1, 0.64)):
        with pytest.raises(ParcelError, match="close packing"):
            seed_parcels(cells, geom, (lo, hi), frac, 1e-4, 2500.0, parcels_per_cell=5, eps_cp=eps_cp, rng=0)
    with pytest.raises(ParcelError, match="exactly one"):
        seed_parcels(cells, geom, (lo, hi), 0.1, 1e-4, 2500.0, rng=0)
    with pytest.raises(ParcelError, match="exactly one"):
        seed_parcels(cells, geom, (lo, hi), 0.1, 1e-4, 2500.0, parcels_per_cell=5, weight=10.0, rng=0)


def test_unknown_model_names_list_the_choices():
    """Unknown drag law (ParticlePhase) and solid-stress model (StressModel): ValueError whose message names
    every valid choice; ParcelError is a ValueError too."""
    geom, cells = sphere_cells(8)
    with pytest.raises(ValueError, match="unknown drag law") as err:
        ParticlePhase(cells, geom, ParticleSettings(drag_law="stokes"))
    assert all(repr(name) in str(err.value) for name in DRAG_LAWS)
    with pytest.raises(ValueError, match="unknown solid-stress model") as err:
        StressModel("harris")
    assert all(repr(name) in str(err.value) for name in STRESS_MODELS)
    assert issubclass(ParcelError, ValueError) and issubclass(ParcelError, cp.CutCellPicError)


def test_gargs_rules_only_ever_push_away_from_the_pack():
    """Every one of Garg's rules (bump, rebound, slow down, case 1a, eps_max) changes a component by an impulse
    along D = −∂χ/∂x_d or not at all, whatever u, v_s and g: (1 + e1)(U − u) and (e2 − 1) u take D's sign in
    the branches that apply them, −(1 + e1) u too where case 1a or eps_max acts.  So A_coll is a repulsion from
    the packs that nothing pushes back on (the uniform bed's missing weight, README).  Random states reaching
    every branch; with D = 0 nothing changes."""
    rng = np.random.default_rng(11)
    garg = StressModel("garg", e1=0.3, e2=0.5).parameters()
    changed = 0
    for _ in range(20000):
        u, big_u = rng.normal(0, 0.3, 2) * (rng.random(2) < 0.95)
        grad_chi = rng.normal(0, 50) * (rng.random() < 0.9)
        g, here, overpacked = -9.81 * rng.choice([-1, 1]), rng.random() < 0.5, rng.random() < 0.3
        impulse = corrected_component(garg, u, big_u, 0.0, grad_chi, g, 0.0, here, overpacked) - u
        assert impulse * -grad_chi >= 0.0
        if grad_chi == 0.0:
            assert impulse == 0.0
        changed += impulse != 0.0
    assert changed > 5000


def test_exa_garg_is_the_mfix_exa_push_then_gargs_rules():
    """exa-garg, component by component: the mfix-exa correction of Ṽ by ∂τ (clipped against
    (1+e)(v_s − Ṽ)), then Garg's rules with ∂χ on that result — over random states that reach every
    branch; its χ starts at eps_hold, its τ is mfix-exa's."""
    rng = np.random.default_rng(3)
    combined = StressModel("exa-garg", eps_hold=0.66)
    exa = StressModel("mfix-exa").parameters()
    garg = StressModel("garg").parameters()
    both = combined.parameters()
    branches = set()
    for _ in range(2000):
        u, big_u = rng.normal(0, 0.3, 2)
        grad_tau, grad_chi = rng.normal(0, 50, 2) * (rng.random(2) < 0.8)
        g, scale, here = -9.81 * rng.choice([-1, 1]), rng.uniform(0, 1e-3), rng.random() < 0.5
        pushed = corrected_component(exa, u, big_u, grad_tau, 0.0, g, scale, here, False)
        expected = corrected_component(garg, pushed, big_u, 0.0, grad_chi, g, scale, here, False)
        assert corrected_component(both, u, big_u, grad_tau, grad_chi, g, scale, here, False) == expected
        branches.add((pushed != u, expected != pushed))
    assert branches == {(False, False), (False, True), (True, False), (True, True)}
    eps_s = np.array([0.5, 0.61, 0.65, 0.7])
    tau, chi = combined.cell_fields(eps_s)
    assert np.array_equal(tau, StressModel("mfix-exa").cell_fields(eps_s)[0])
    assert np.array_equal(chi, [0, 0, 0, 0.7])
    with pytest.raises(ValueError, match="eps_hold"):
        StressModel("exa-garg", eps_cp=0.6, eps_hold=0.55)


# ---------------------------------------------------------------------------------------------
# 6. seeding
# ---------------------------------------------------------------------------------------------

def clipped_convex_volume(geom, lo, hi):
    """Volume of the convex faceted vessel ∩ box (qhull half-space intersection): independent of the cut cells."""
    halfspaces = [np.append(n, -n @ tri[0]) for tri, n in zip(geom.triangles, geom.normals)]
    for d in range(3):
        e = np.eye(3)[d]
        halfspaces += [np.append(-e, lo[d]), np.append(e, -hi[d])]
    interior = 0.5 * (np.asarray(lo) + np.asarray(hi))
    return ConvexHull(HalfspaceIntersection(np.array(halfspaces), interior).intersections).volume


REGION = ((-0.02, -0.03, 0.0), (0.06, 0.06, 0.06))  # a box cut by the sphere's wall (and by its own faces)


def test_seeded_parcels_are_in_the_fluid_and_reproducible():
    """Seeding the cut box REGION of the sphere: every parcel is in the fluid (points_in_fluid, and inside every
    facet plane of the sphere and inside the box), the same rng seed gives identical parcels, another seed
    different ones."""
    geom, cells = sphere_cells(16)
    a = seed_parcels(cells, geom, REGION, 0.2, 2e-4, 2500.0, parcels_per_cell=8, rng=42)
    b = seed_parcels(cells, geom, REGION, 0.2, 2e-4, 2500.0, parcels_per_cell=8, rng=42)
    c = seed_parcels(cells, geom, REGION, 0.2, 2e-4, 2500.0, parcels_per_cell=8, rng=43)
    assert len(a) > 1000
    assert points_in_fluid(cells, geom, a.position).all()
    assert (convex_signed_distance(geom, a.position) < 0).all()
    assert np.all((a.position >= REGION[0]) & (a.position <= REGION[1]))
    for name in ("position", "velocity", "diameter", "density", "weight"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.position[: len(c)], c.position[: len(a)])


@pytest.mark.parametrize("how", ["parcels_per_cell", "weight"])
def test_seeded_volume_matches_fluid_volume_of_a_cut_region(how):
    """Seeded solids volume Σ V_p is compared with ε_s × (volume of the faceted sphere ∩ REGION, by qhull),
    within 1 %; and (once) with a callable region, the sphere's upper half z > 0: half the faceted volume."""
    geom, cells = sphere_cells(16)
    frac = 0.3
    kw = dict(parcels_per_cell=8) if how == "parcels_per_cell" else dict(weight=1000.0)
    exact = clipped_convex_volume(geom, REGION[0], REGION[1])
    parcels = seed_parcels(cells, geom, REGION, frac, 2e-4, 2500.0, rng=1, **kw)
    assert parcels.volume.sum() == pytest.approx(frac * exact, rel=1e-2)
    if how == "parcels_per_cell":  # a callable region: the sphere's upper half (sampled everywhere)
        half = 0.5 * geom.enclosed_fluid_volume  # the icosphere is symmetric about z = 0
        upper = seed_parcels(cells, geom, lambda x: x[:, 2] > 0, frac, 2e-4, 2500.0, rng=1, **kw)
        assert upper.volume.sum() == pytest.approx(frac * half, rel=1e-2)
        assert np.all(upper.position[:, 2] > 0)
