"""Crushable bone: the study's softened von Mises tissue in particles that hold pores.

A partial-volume particle (bone fraction phi_0 < 1, :mod:`bonesph.specimen.particles`)
is a piece of trabecular bone with its pores, not a piece of solid tissue. Under the
softened von Mises law (:mod:`.softened_von_mises`) it flows at constant volume, so it
cannot do what the resolved structure does under an implant: crush, close its pores and
harden as its debris packs (issue 17: at 0.277 mm the particles are too strong at small
strain and lack the depth hardening of the 0.139 mm model). This law gives it both.

Yield surface (Deshpande & Fleck 2000, J Mech Phys Solids 48:1253, the self-similar
ellipse of metal foams; Kelly & McGarry 2012, J Mech Behav Biomed Mater 9:184 for
trabecular bone), on the tissue stress sigma the partial-volume scaling hands the law:

    sigma_e = sqrt((q^2 + alpha^2 p^2) / (1 + (alpha / 3)^2)) <= g sigma_u(k),

q = sqrt(3 J2), p = tr(sigma) / 3, sigma_u the study's uniaxial curve of the
accumulated plastic strain k (the normalisation makes the uniaxial yield sigma_u for
every alpha: the curve keeps its meaning). Associated flow deps_p = dlambda
d sigma_e / d sigma, dk = dlambda (sigma : deps_p = sigma_e dk), so the plastic volume
strain is e_v += dlambda alpha^2 p / ((1 + (alpha/3)^2) sigma_e) (negative: pores close).

The pores: the particle's bone fraction is phi = phi_0 exp(-e_v) (mass kept, volume
lost), at most 1. Its surface's shape follows its porosity,

    alpha^2 = alpha_0^2 (1 - phi),     alpha_0^2 = 9 / 2 (1 - 2 nu_p) / (1 + nu_p),

alpha_0 that of a foam of plastic Poisson ratio nu_p (Deshpande & Fleck's eq. 2.6; 0
for open-cell foams and trabecular bone under crush, hence the default), and alpha = 0
for solid tissue: a particle with phi_0 = 1, or one crushed to full density, is the
softened von Mises tissue, bit for bit (the same return, :func:`radial_return`).
Densification: moduli and flow stress scale by g = (phi / phi_0)^n (n the densification
exponent, by default min(1, rho) k of the partial-volume particle, so that at rho = 1
phi_0^k g = phi^k: a crushed particle is the partial-volume particle of its new bone
fraction, and at full density solid bone; experiment.bone_model.crush_setup). g is taken
at the start of each step (explicit in e_v; its change per step is n |de_v|, a few 1e-5
in the runs). Only compaction hardens: g uses min(e_v, 0), so a particle dilated in
tension (e_v > 0) first closes what it opened.

Return (one explicit step; Simo & Hughes 1998 ch. 3 for the structure): the elastic
trial with moduli g lambda, g G after the Jaumann rotation; divided by g, the problem is
the tissue's. With t = dlambda / sigma_e the return is closed form in t,

    s = s_tr / (1 + 3 G t / b),   p = p_tr / (1 + K alpha^2 t / b),   b = 1 + (alpha/3)^2,

and t solves Psi(t) = sigma_u(k + t Psi(t)), Psi(t) the sigma_e of that stress (a scalar
root, bracketed, Illinois regula falsi: :func:`ellipse_return`).

Packed parameter vector: that of softened_von_mises (``pack``) followed by
[alpha_0^2, n]. State per particle: [k, e_v, ln phi_0]; :func:`initial_state` writes
ln phi_0 from the model's bone fractions (0 where it has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.materials import softened_von_mises as _svm
from bonesph.sph.materials.elastic import (P_LAMBDA, P_SHEAR, jaumann_elastic_trial, jaumann_trial,
                                           scaled_deviator, store_stress, von_mises_split)
from bonesph.sph.materials.loops import MaterialLoops
from bonesph.sph.materials.softened_von_mises import P_TABLE, P_TABLE_SIZE, flow_stress_at, radial_return
from bonesph.sph.retarget import device_function

__all__ = ["CrushableBoneParams", "N_STATE", "pack", "stress_update_point", "compiled_point", "update_range",
           "stress_update_reference", "initial_state", "max_stiffening", "alpha0_squared", "ellipse_return"]

#: [k, e_v, ln phi_0]: accumulated plastic strain, plastic volume strain, initial bone fraction.
N_STATE = 3
S_K, S_EV, S_LNPHI = 0, 1, 2
#: the largest number of Illinois iterations of the return (converges in 5-12)
_MAX_ITER = 80
_OWNER = "CrushableBoneParams"


def alpha0_squared(plastic_poisson_ratio: float) -> float:
    """alpha_0^2 = 9/2 (1 - 2 nu_p) / (1 + nu_p) (Deshpande & Fleck 2000, eq. 2.6)."""
    nu = plastic_poisson_ratio
    return 4.5 * (1.0 - 2.0 * nu) / (1.0 + nu)


@dataclass(frozen=True, kw_only=True)
class CrushableBoneParams(_svm.SoftenedVonMisesParams):
    """The softened von Mises tissue (every field of SoftenedVonMisesParams) in particles
    that crush (module docstring).

    Args:
        plastic_poisson_ratio: nu_p of the porous particle's plastic flow as phi -> 0, in
            [-0.5, 0.5) (0: crush without lateral spread, open-cell foams and trabecular
            bone; 0.5 would be von Mises; below 0 the particle crushes more readily than a
            foam, alpha_0^2 up to 18).
        densification_exponent: n of g = (phi / phi_0)^n; None: the case's partial-volume
            stress exponent (set when the case is assembled).
    """

    plastic_poisson_ratio: float = 0.0
    densification_exponent: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        nu = self.plastic_poisson_ratio
        if not (math.isfinite(nu) and -0.5 <= nu < 0.5):
            raise InputError(f"{_OWNER}: plastic_poisson_ratio = {nu!r} is not in [-0.5, 0.5)",
                             "give the porous particle's plastic Poisson ratio, 0 for crushing bone")
        n = self.densification_exponent
        if n is not None and not (math.isfinite(n) and 0.0 <= n <= 10.0):
            raise InputError(f"{_OWNER}: densification_exponent = {n!r} is not in [0, 10]",
                             "give the exponent n of (phi / phi_0)^n (the partial-volume exponent, about 1.5-2.5), "
                             "or leave it out to use the case's")

    @property
    def alpha0_squared(self) -> float:
        return alpha0_squared(self.plastic_poisson_ratio)


def pack(params: CrushableBoneParams) -> np.ndarray:
    """softened_von_mises.pack(params) followed by [alpha_0^2, n] (n = 0 when unset:
    no densification)."""
    n = params.densification_exponent
    return np.concatenate([_svm.pack(params), [params.alpha0_squared, 0.0 if n is None else float(n)]])


def initial_state(state: np.ndarray, idx: np.ndarray, bone_fraction: np.ndarray | None) -> None:
    """Write ln phi_0 of the particles ``idx`` (0: solid where no fraction is given); the
    fractions are the model's, in (0, 1]."""
    state[idx, S_K] = 0.0
    state[idx, S_EV] = 0.0
    state[idx, S_LNPHI] = 0.0 if bone_fraction is None else np.log(bone_fraction[idx])  # in (0, 1]: build_model


def max_stiffening(params: CrushableBoneParams, bone_fraction: np.ndarray) -> np.ndarray:
    """The largest g = phi_0^-n a particle of bone fraction phi_0 can reach (full density):
    its wave speed can grow by sqrt(g) (the model's stable step takes it)."""
    n = params.densification_exponent or 0.0
    return np.asarray(bone_fraction, float) ** (-n)  # in (0, 1]: build_model checks it


@device_function
def ellipse_psi(t, q, pm, a2, b, g3, kb):
    """sigma_e of the returned stress at t: q / (1 + 3 G t / b), p / (1 + K a2 t / b)."""
    fq = 1.0 / (1.0 + g3 * t / b)
    fp = 1.0 / (1.0 + kb * a2 * t / b)
    return math.sqrt(((q * fq) ** 2 + a2 * (pm * fp) ** 2) / b)


@device_function
def ellipse_return(p, k, r0, q, pm, a2, b, g3, kb, se):
    """The root t >= 0 of R(t) = Psi(t) - sigma_u(k + t Psi(t)) from sigma_e = se >
    r0 = sigma_u(k) (R(0) > 0): bracketed by doubling, then Illinois regula falsi. Returns
    (t, Psi(t)). g3 = 3 G, kb = K (the tissue's)."""
    lo = 0.0
    flo = se - r0
    hi = 4.0 * flo * b / (se * (g3 + kb * a2)) + 1e-30
    psi = ellipse_psi(hi, q, pm, a2, b, g3, kb)
    r, j = flow_stress_at(p, k + hi * psi)
    fhi = psi - r
    n = 0
    while fhi > 0.0 and n < 200:  # R -> -sigma_u < 0 as t grows (sigma_u > 0)
        lo = hi
        flo = fhi
        hi = 2.0 * hi
        psi = ellipse_psi(hi, q, pm, a2, b, g3, kb)
        r, j = flow_stress_at(p, k + hi * psi)
        fhi = psi - r
        n += 1
    if fhi > 0.0:
        return hi, psi
    side = 0
    t = hi
    for _ in range(_MAX_ITER):
        t = (lo * fhi - hi * flo) / (fhi - flo)
        psi = ellipse_psi(t, q, pm, a2, b, g3, kb)
        r, j = flow_stress_at(p, k + t * psi)
        f = psi - r
        if f > 0.0:
            lo = t
            flo = f
            if side == 1:
                fhi *= 0.5
            side = 1
        else:
            hi = t
            fhi = f
            if side == -1:
                flo *= 0.5
            side = -1
        if abs(f) <= 1e-13 * se or hi - lo <= 1e-15 * hi:
            break
    return t, psi  # psi = Psi(t): the loop runs at least once


def stress_update_point(sig, D, Wsp, dt, state, p):
    """One explicit step of the crushable tissue at one particle, in place (module
    docstring); the solid particle's step is softened_von_mises's, bit for bit.

    Args:
        sig: Cauchy (tissue) stress, overwritten with the end-of-step stress [MPa] (3, 3).
        D: rate of deformation [1/s] (3, 3); Wsp: spin [1/s] (3, 3); dt: step [s].
        state: [k, e_v, ln phi_0], updated in place.
        p: packed parameters (:func:`pack`).

    Returns:
        Plastic dissipation of the step per unit volume sigma : deps_p [MPa].
    """
    m = int(p[P_TABLE_SIZE])
    a0 = p[P_TABLE + 2 * m]
    nd = p[P_TABLE + 2 * m + 1]
    lphi = state[S_LNPHI]
    ev = state[S_EV]
    evc = ev if ev < 0.0 else 0.0
    if evc < lphi:
        evc = lphi
    g = 1.0
    a2 = 0.0
    if lphi < 0.0:  # a porous particle (solid ones: g = 1, alpha = 0 exactly)
        g = math.exp(-nd * evc)
        a2 = a0 * (1.0 - math.exp(lphi - evc))
    lam = p[P_LAMBDA] * g
    gg = p[P_SHEAR] * g
    s00, s11, s22, s01, s02, s12 = jaumann_trial(sig, D, Wsp, dt, lam, gg + gg)
    g3 = 3.0 * p[P_SHEAR]
    mean, d00, d11, d22, q = von_mises_split(s00, s11, s22, s01, s02, s12)
    inv = 1.0 / g
    # the tissue's (divided by g) von Mises stress and pressure
    q = q * inv
    pm = mean * inv
    k = state[S_K]
    r, j = flow_stress_at(p, k)
    diss = 0.0
    if a2 <= 0.0:
        if q > r:
            dk, qn = radial_return(p, k, j, q, g3)
            s00, s11, s22, s01, s02, s12 = scaled_deviator(mean, qn / q, d00, d11, d22, s01, s02, s12)
            state[S_K] = k + dk
            diss = g * qn * dk
    else:
        b = 1.0 + a2 / 9.0
        se = math.sqrt((q * q + a2 * pm * pm) / b)
        if se > r:
            kb = p[P_LAMBDA] + 2.0 * p[P_SHEAR] / 3.0
            t, psi = ellipse_return(p, k, r, q, pm, a2, b, g3, kb, se)
            fq = 1.0 / (1.0 + g3 * t / b)
            fp = 1.0 / (1.0 + kb * a2 * t / b)
            s00, s11, s22, s01, s02, s12 = scaled_deviator(mean * fp, fq, d00, d11, d22, s01, s02, s12)
            dl = t * psi
            state[S_K] = k + dl
            state[S_EV] = ev + t * a2 * (pm * fp) / b
            diss = g * psi * dl
    store_stress(sig, s00, s11, s22, s01, s02, s12)
    return diss


# --- compiled versions, built on first use (bonesph.sph.materials.loops) -----------

_LOOPS = MaterialLoops(stress_update_point, N_STATE, "crushable_bone")
compiled_point = _LOOPS.compiled_point
update_range = _LOOPS.update_range


# --- NumPy reference ----------------------------------------------------------------

def stress_update_reference(sig, D, Wsp, dt, state, params: CrushableBoneParams):
    """Plain NumPy / SciPy version of :func:`stress_update_point` (the test oracle).

    Solved differently from the kernel: in the actual (not g-divided) stresses, for the
    plastic multiplier dlambda itself, by Brent's method on
    sigma_e(dlambda) - g sigma_u(k + dlambda) with the stress of each trial dlambda from
    the closed-form return of the ellipse written in dlambda and the unknown sigma_e
    (a fixed point of sigma_e solved inside by bisection), particle by particle.

    Returns:
        (sig_new (n, 3, 3), state_new (n, 3), diss (n,)), float64.
    """
    from scipy.optimize import brentq

    sig = np.asarray(sig, np.float64)
    state = np.asarray(state, np.float64)
    n_d = params.densification_exponent or 0.0
    a0 = params.alpha0_squared
    kt, st = params.hardening_table
    G, K = params.shear_modulus, params.bulk_modulus
    out = np.empty_like(sig)
    state_new = state.copy()
    diss = np.zeros(sig.shape[0])
    for i in range(sig.shape[0]):
        k, ev, lphi = state[i, :3]
        evc = min(max(min(ev, 0.0), lphi), 0.0)
        g = math.exp(-n_d * evc) if lphi < 0 else 1.0
        a2 = a0 * (1.0 - math.exp(lphi - evc)) if lphi < 0 else 0.0
        trial = jaumann_elastic_trial(sig[i:i + 1], D[i:i + 1], Wsp[i:i + 1], dt, g * params.lame_lambda, g * G)[0]
        pm = np.trace(trial) / 3.0
        dev = trial - pm * np.eye(3)
        q = math.sqrt(1.5 * np.sum(dev * dev))
        b = 1.0 + a2 / 9.0

        def sigma_e(qq, pp):
            return math.sqrt((qq * qq + a2 * pp * pp) / b)

        def returned(dl):
            # the ellipse's return at multiplier dl, in the unknown sigma_e = Y of its stress
            def fixed(y):
                qn = q / (1.0 + 3.0 * g * G * dl / (b * y))
                pn = pm / (1.0 + g * K * a2 * dl / (b * y))
                return sigma_e(qn, pn) - y
            y_hi = sigma_e(q, pm)
            y_lo = 1e-14 * y_hi
            if dl <= 0:
                y = y_hi
            elif fixed(y_lo) <= 0:  # returned to the apex: no stress left
                y = y_lo
            else:
                y = brentq(fixed, y_lo, y_hi, xtol=1e-15 * y_hi, rtol=1e-15)
            return (q / (1.0 + 3.0 * g * G * dl / (b * y)), pm / (1.0 + g * K * a2 * dl / (b * y)), y)

        y0 = g * float(np.interp(k, kt, st))
        if sigma_e(q, pm) <= y0:
            out[i] = trial
            continue
        def resid(dl):
            return returned(dl)[2] - g * float(np.interp(k + dl, kt, st))
        hi = 1e-12
        while resid(hi) > 0:
            hi *= 2.0
        dl = brentq(resid, 0.0, hi, xtol=1e-16, rtol=1e-15)
        qn, pn, y = returned(dl)
        out[i] = pn * np.eye(3) + (qn / q) * dev
        state_new[i, 0] = k + dl
        if a2 > 0:
            state_new[i, 1] = ev + dl * a2 * pn / (b * y)
        diss[i] = y * dl
    return out, state_new, diss
