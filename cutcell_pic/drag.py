"""Gas–particle drag laws, as the coefficient per unit particle volume β̃ = β / ε_s [kg/m^3/s].

A parcel of volume V_p (all its real particles) feels F = β̃ V_p (u_g − v_p) (MFIX "model A",
with the buoyancy −V_p ∇p added separately), so its relaxation time is τ_p = ρ_p / β̃.  The gas
feels the opposite force through the deposited β̃ V_p.  Writing β / ε_s keeps the single-particle
limit ε_s → 0 finite.  Re = ε_g ρ_g |u_g − v_p| d / μ is the particle Reynolds number.

Laws (choose by name in a scene, ``DRAG_LAWS``):

- ``"schiller-naumann"`` (single sphere): C_d = 24/Re (1 + 0.15 Re^0.687) (Re < 1000; 0.44 above),
  β̃ = ¾ C_d ρ_g |u − v| / d, with no voidage correction.
- ``"wen-yu"`` (Wen & Yu 1966): the same C_d with Re = ε_g ρ_g |u − v| d/μ, β̃ = ¾ C_d ε_g ρ_g |u − v| / d · ε_g^−2.65.
- ``"ergun"`` (Ergun 1952): β̃ = 150 ε_s μ / (ε_g d²) + 1.75 ρ_g |u − v| / d.
- ``"gidaspow"`` (Gidaspow 1994, the seed's "Wen & Yu / Ergun"): Ergun for ε_g < 0.8, Wen–Yu above.
- ``"none"``: no drag (ballistic parcels, for wall and energy checks).
"""

from __future__ import annotations

from numba import njit

SCHILLER_NAUMANN, WEN_YU, ERGUN, GIDASPOW, NO_DRAG = 0, 1, 2, 3, 4
DRAG_LAWS = {"schiller-naumann": SCHILLER_NAUMANN, "wen-yu": WEN_YU, "ergun": ERGUN, "gidaspow": GIDASPOW,
             "none": NO_DRAG}


def drag_law_id(name: str) -> int:
    try:
        return DRAG_LAWS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown drag law {name!r}; choose one of {sorted(DRAG_LAWS)}") from None


@njit(cache=True, inline="always", error_model="numpy")
def _sphere_cd_times_re(re):
    """C_d · Re for a sphere (Schiller–Naumann below Re = 1000, C_d = 0.44 above)."""
    if re < 1000.0:
        return 24.0 * (1.0 + 0.15 * re ** 0.687)
    return 0.44 * re


@njit(cache=True, error_model="numpy")
def drag_per_volume(law, eps_g, slip, diameter, rho_g, mu):
    """β̃ = β/ε_s [kg/m^3/s] for one particle: ``slip`` = |u_g − v_p|, ``eps_g`` the local gas fraction."""
    if law == NO_DRAG:
        return 0.0
    eps_g = min(max(eps_g, 1e-3), 1.0)
    eps_s = 1.0 - eps_g
    if law == SCHILLER_NAUMANN:
        re = rho_g * slip * diameter / mu
        return 0.75 * mu * _sphere_cd_times_re(re) / (diameter * diameter)
    if law == ERGUN or (law == GIDASPOW and eps_g < 0.8):
        return 150.0 * eps_s * mu / (eps_g * diameter * diameter) + 1.75 * rho_g * slip / diameter
    re = eps_g * rho_g * slip * diameter / mu
    # ¾ C_d ε_g ρ |u−v| / d · ε_g^−2.65 with C_d = (C_d Re)/Re and Re = ε_g ρ |u−v| d / μ
    return 0.75 * mu * _sphere_cd_times_re(re) / (diameter * diameter) * eps_g ** -2.65


def terminal_velocity(law: str, diameter: float, rho_p: float, rho_g: float, mu: float, g: float = 9.81,
                      eps_g: float = 1.0) -> float:
    """Settling speed where drag balances weight less buoyancy, (ρ_p − ρ_g) g = β̃(v) v (bisection)."""
    law_id = drag_law_id(law)
    lo, hi = 0.0, 1.0
    while hi * drag_per_volume(law_id, eps_g, hi, diameter, rho_g, mu) < (rho_p - rho_g) * g:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid * drag_per_volume(law_id, eps_g, mid, diameter, rho_g, mu) < (rho_p - rho_g) * g:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
