"""Frictional solid-stress models A_coll: the velocity correction Ṽ_p → V_p^{n+1} near close packing.

Each model works from cell fields (τ, χ or both), their gradients on the open faces (zero through walls
and closed faces) interpolated to the parcel, and the local mean solids velocity v_s.  Choose
one by name in a scene (``STRESS_MODELS``); "none" builds nothing.

``"snider"`` — Snider (2001), isotropic stress (Harris & Crighton):
    τ = P_s ε_s^β / max(ε_cp − ε_s, ϵ (1 − ε_s)),   δV = −Δt ∇τ / (ρ_p ε_s),
    per direction k, where (∇τ)·e_k ≤ 0:  V'_k = min(δV_k, (1+γ)(v_s − Ṽ_p)_k),  V_k = max(V'_k, 0)
    (and mirrored where (∇τ)·e_k > 0);  V^{n+1} = Ṽ_p + V.

``"garg"`` — Garg et al. (2013, MFIX-PIC), colouring function χ = ε_s where ε_s ≥ ε_cp, else 0,
    D = −∇χ gives only a direction.  As MFIX 2016 applied it, per direction d with D_d ≠ 0
    (u = Ṽ_d, U = v_s,d, rel = u − U):
      u·U > 0, u·D > 0 (leaving the pack):    |U| > |u| → u = U − e1 rel   ("bump")
      u·U > 0, u·D ≤ 0 (moving into it):      |u| > |U| → u = U − e1 rel   ("rebound")
                                              else        u = e2 u         ("slow down", case 1b)
      u·U ≤ 0:                                U·D > 0   → u = U − e1 rel
    and, with ``case_1a``, a parcel falling into a pack (D·g < 0, u·g > 0) always rebounds,
    u = −e1 u — the fix the seed says made the solver unconditionally stable.  It rebounds what the
    parcel gained in the step too, so one resting on a held pack leaves each step at about +e1 g Δt:
    a pack at rest rattles at a speed ∝ Δt, its cells' ε_s stepping together (the sedimentation
    channel, settled: |Δε_s| 0.0027 / 0.0006 / 0.00014 a step at Δt = 2 / 1 / 0.5 ms, its fullest
    cell 0.677 / 0.606 / 0.601; docs/measurements.md).  With ``eps_max``,
    in cells at ε_s ≥ eps_max a parcel moving into denser packing along any direction rebounds
    the same way (u·D < 0 → u = −e1 u), in any pack, held or not.

    Why ``eps_max``: the rules bound no packing.  "Slow down" only halves a parcel's step into a
    pack that moves as a whole with it, and case 1a acts along gravity in held packs; a free
    pack the gas presses together (or one whose hold flickers with parcel noise) fills on.  The
    uniformly fluidized bed on the seed's grid ran 7.57 s with Garg's model and then overfilled a
    cell four rows above the floor to ε_s > 1 (its neighbour above was a void, its pack's hold
    came and went between steps); with eps_max = 0.64 the run reached 10 s, its fullest cell at
    most 0.81 after 1.5 s (0.85 in the first 0.25 s, as without it; restarted from the 7.2 s checkpoint: through 7.57 s, peak 0.90, back to 0.71; README).

    Garg's corrections are not momentum-conserving: a rebound pushes the parcel without pushing
    the pack back, and case 1a takes the pack to be at rest, held by a wall.  Every rule's impulse
    ((1 + e1)(U − u), (e2 − 1) u, −(1 + e1) u) points along D or is nil, whatever u and U
    (`test_gargs_rules_only_ever_push_away_from_the_pack`): A_coll repels parcels from the packs, and
    its net force is the imbalance between the parcels met above and below them: up in the uniform
    bed under Garg, frozen, parcels falling onto packs (+0.026 of its weight over 1.5–3 s), down under
    exa-garg, the gas driving parcels up into them (−0.080; docs/measurements.md).  That is right for a
    bed resting on a floor, which passes the push on to the wall; a pack that rests on nothing
    (in a fluidized bed cells reach ε_cp only by parcel-count noise) cannot give that momentum,
    and there the rebounds were a spurious body force carrying ~8 % of the uniform bed's weight
    (Δp ≈ 0.9 W/A; the measured momentum budget in the solids).  With ``wall_supported``
    (default) case 1a acts only in packs connected through packed cells (ε_s ≥ ε_cp,
    26-neighbours) to a wall that gravity pushes them against, and in the cells next to them
    (`ParticlePhase.wall_supported_packs`); the other rules act everywhere.  Two more rules of this
    package, also only with ``wall_supported``, for walls that are not floors: a packed column
    standing on an opening (down along g to a cell an outlet cuts, with no seat between) is not
    held, and in the cells a sloped seat cuts (one with no facet whose unit normal n has
    1 − n·ĝ ≤ 1e-9, such as a hopper's cone) case 1a acts along the seat's unit normal instead of
    along g (`sloped_case_1a`), so the pack slides along a frictionless cone.  Along g, case 1a
    stopped every parcel moving down through the hopper's pack where the cell below was the
    denser: its cone stood as a floor, a narrow channel drained over the outlet (funnel flow) at
    0.58–0.61 × Beverloo's rate on 1–0.625 cm cells; with both rules the whole pack moves down
    (mass flow, as a frictionless 28° cone gives) at 0.70 / 0.73 / 0.65 × on 1 / 0.8 / 0.625 cm
    cells (docs/measurements.md).

``"mfix-exa"`` — the later MFIX / MFiX-Exa limiter: Snider's stress and per-direction limiter with
    the drag implicit in the correction, δV = −Δt ∇τ / (ρ_p ε_s (1 + Δt/τ_p)), clipped against
    (1+e)(v_s − Ṽ_p).

``"exa-garg"`` — this package's combination: the mfix-exa push (τ with its singularity at ε_cp),
    then Garg's rules (with case 1a) on its result, with χ = ε_s where ε_s ≥ ε_hold (default 0.64,
    random close packing of equal spheres; Scott & Kilgour 1969), else 0.  With the push a pack
    near ε_cp flows toward lower packing and the Kuipers jet bubbles (with Garg's model alone the
    jet became a standing spout that drew the annulus' gas, and the bed carried 0.85 of its weight;
    Garg alone with its rules from 0.63 instead of 0.6: 0.90, one seed); the push cannot stop a pack that moves as a whole (the clip
    allows no more than (1+e)(v_s − Ṽ), and mfix-exa alone overfilled cells to ε_s > 1 within
    1.5 s), which Garg's rules do above ε_hold.  Measured (README): with e = 0 (``restitution``:
    a slow parcel is brought up to the local mean, not past it) the Kuipers jet carries 1.03 of its
    weight over ten seeds (0.99 and 1.00 over earlier realizations, the latter also with 4× and
    10× the parcels; e = 0.85: 0.965, 0.92, 0.91); the
    uniformly fluidized bed 1.09 (e = 0.85) / 1.20 (e = 0) (Garg alone: 0.97), so that scene keeps
    Garg's model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

NO_STRESS, SNIDER, GARG, MFIX_EXA, EXA_GARG = 0, 1, 2, 3, 4
STRESS_MODELS = {"none": NO_STRESS, "snider": SNIDER, "garg": GARG, "mfix-exa": MFIX_EXA, "exa-garg": EXA_GARG}
PUSHING = (SNIDER, MFIX_EXA, EXA_GARG)  # the models with a stress τ that pushes parcels down its gradient
PACKING = (GARG, EXA_GARG)  # the models with Garg's colouring function χ and rules


@dataclass(frozen=True)
class StressModel:
    """A solid-stress model and its parameters.

    eps_cp : close-packed solids fraction ε_cp
    pressure : P_s [Pa] (Snider, mfix-exa)
    exponent : β of ε_s^β (Snider, mfix-exa)
    nonsingular : ϵ of the denominator (Snider, mfix-exa)
    restitution : γ (Snider) or e (mfix-exa) of the (1+γ)(v_s − Ṽ) clip (MFIX-PIC default en1 = 0.85)
    e1, e2 : Garg's frictional coefficients of restitution (recommended 0.3–0.6)
    case_1a : Garg's "always rebound" fix (switch off to reproduce the failure the seed reports)
    wall_supported : case 1a only in (and next to) packs held by a wall; False: everywhere, as
        Garg and MFIX apply it
    eps_hold : exa-garg: the solids fraction from which Garg's rules act (≥ eps_cp)
    eps_max : Garg's rules, exa-garg: the solids fraction from which a parcel moving into denser
        packing rebounds along every direction, held pack or not (None: off)
    """

    name: str = "garg"
    eps_cp: float = 0.6
    pressure: float = 100.0
    exponent: float = 3.0
    nonsingular: float = 1e-7
    restitution: float = 0.85
    e1: float = 0.3
    e2: float = 0.5
    case_1a: bool = True
    wall_supported: bool = True
    eps_hold: float = 0.64
    eps_max: float | None = None

    def __post_init__(self):
        if self.name not in STRESS_MODELS:
            raise ValueError(f"unknown solid-stress model {self.name!r}; choose one of {sorted(STRESS_MODELS)}")
        if not 0 < self.eps_cp < 1:
            raise ValueError(f"close packing eps_cp must lie in (0, 1), not {self.eps_cp}")
        if self.model_id == EXA_GARG and not self.eps_cp <= self.eps_hold < 1:
            raise ValueError(f"exa-garg's eps_hold must lie in [eps_cp, 1) = [{self.eps_cp}, 1), not {self.eps_hold}")
        if self.eps_max is not None and not self.eps_cp < self.eps_max < 1:
            raise ValueError(f"eps_max must lie in (eps_cp, 1) = ({self.eps_cp}, 1), not {self.eps_max}")

    @property
    def model_id(self) -> int:
        return STRESS_MODELS[self.name]

    @property
    def packing_rules(self) -> bool:
        """Whether Garg's rules (and case 1a) act."""
        return self.model_id in PACKING

    def cell_fields(self, eps_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(τ, χ) per cell from the solids fraction; zero for a model that does not use one."""
        zero = np.zeros_like(eps_s)
        hold = self.eps_hold if self.model_id == EXA_GARG else self.eps_cp
        chi = np.where(eps_s >= hold, eps_s, 0.0) if self.packing_rules else zero
        if self.model_id not in PUSHING:
            return zero, chi
        denom = np.maximum(self.eps_cp - eps_s, self.nonsingular * (1.0 - eps_s))
        return self.pressure * eps_s ** self.exponent / denom, chi

    def parameters(self) -> tuple:
        """Packed parameters for the kernels: (model, γ/e, e1, e2, case_1a), floats.

        A tuple, not an array: each inlined per-parcel call that takes an array costs numba two
        atomic reference-count updates: ~10 % of the particle step at 10⁶ parcels (bench_parcels box, ten
        alternating pairs: median 158 against 177 ms)."""
        return (float(self.model_id), float(self.restitution), float(self.e1), float(self.e2),
                1.0 if self.case_1a else 0.0)


@njit(cache=True, inline="always", error_model="numpy")
def stress_scale(params, eps_s, rho_p, dt, tau_p):
    """The factor of −∇τ in δV: Δt / (ρ_p ε_s) (Snider), Δt / (ρ_p ε_s (1 + Δt/τ_p)) (mfix-exa,
    exa-garg); 0 for the models that do not use it."""
    model = int(params[0])
    if model != SNIDER and model != MFIX_EXA and model != EXA_GARG:
        return 0.0
    scale = dt / (rho_p * max(eps_s, 1e-6))
    if model != SNIDER:
        scale /= 1.0 + dt / tau_p
    return scale


@njit(cache=True, inline="always", error_model="numpy")
def corrected_component(params, u, big_u, grad_tau, grad_chi, gravity, scale, rebound_here, overpacked):
    """One Cartesian component of Ṽ_p → V^{n+1} by the chosen model (the models act per direction).

    u = Ṽ_d, big_u = v_s,d, grad_tau = ∂τ/∂x_d, grad_chi = ∂χ/∂x_d and gravity = g_d at the parcel;
    ``scale`` from `stress_scale`; ``rebound_here``: Garg's case 1a may act in the parcel's cell;
    ``overpacked``: the cell is at ε_s ≥ eps_max (a parcel moving into denser packing rebounds:
    that includes every parcel case 1a would rebound, u·g > 0 and D·g < 0 giving u·D < 0).
    exa-garg: the mfix-exa push, then Garg's rules on its result.
    """
    model = int(params[0])
    if model == NO_STRESS:
        return u
    if model != GARG:
        dv = -scale * grad_tau
        clip = (1.0 + params[1]) * (big_u - u)
        if grad_tau <= 0.0:
            u += max(min(dv, clip), 0.0)
        else:
            u += min(max(dv, clip), 0.0)
        if model != EXA_GARG:
            return u
    e1, e2 = params[2], params[3]
    big_d = -grad_chi
    if big_d == 0.0:
        return u
    rel = u - big_u
    if u * big_u > 0.0:
        if u * big_d > 0.0:
            if abs(big_u) > abs(u):
                u = big_u - e1 * rel
        elif abs(u) > abs(big_u):
            u = big_u - e1 * rel
        else:
            u = e2 * u
    elif big_u * big_d > 0.0:
        u = big_u - e1 * rel
    if (overpacked and u * big_d < 0.0) or (params[4] > 0.5 and rebound_here and big_d * gravity < 0.0
                                             and u * gravity > 0.0):
        u = -e1 * u
    return u


@njit(cache=True, inline="always", error_model="numpy")
def sloped_case_1a(params, v0, v1, v2, c0, c1, c2, n0, n1, n2):
    """Garg's case 1a in the held cells a sloped seat cuts, along its unit normal n (into the
    wall) instead of along g: a parcel moving towards the seat (V·n > 0) into denser packing
    (∇χ·n > 0, c = ∇χ at the parcel) rebounds along n, V ← V − (1 + e1)(V·n) n, and keeps its
    slide along the seat, as a frictionless wall lets it.  On a floor n = ĝ and this is case 1a as
    `corrected_component` applies it, u_g = −e1 u_g.  This package's extension of Garg et al. (2013)
    to sloped walls: along g, case 1a stopped every parcel moving down through a pack on the
    hopper's cone, so the cone held its pack as a floor would."""
    vn = v0 * n0 + v1 * n1 + v2 * n2
    if params[4] > 0.5 and vn > 0.0 and c0 * n0 + c1 * n1 + c2 * n2 > 0.0:
        push = (1.0 + params[2]) * vn
        return v0 - push * n0, v1 - push * n1, v2 - push * n2
    return v0, v1, v2
