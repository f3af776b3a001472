"""Linear isotropic elasticity in hypoelastic (Jaumann-rate) form.

The stress rate is objective through the Jaumann derivative,

    d(sigma)/dt = W sigma - sigma W + lambda tr(D) I + 2 G D,

with D = sym(L) the rate of deformation and W = skew(L) the spin (L the velocity
gradient, [1/s]). One explicit step of size dt first rotates the stress, then adds the
elastic increment with deps = D dt:

    sigma <- sigma + dt (W sigma - sigma W)
    sigma <- sigma + lambda tr(deps) I + 2 G deps.

Reference: Belytschko, Liu & Moran, *Nonlinear Finite Elements for Continua and
Structures* (2000), sections 5.7 (Jaumann rate) and 5.4 (hypoelasticity); Libersky et
al., J. Comput. Phys. 109 (1993) 67-75 for its use in SPH solids.

Packed parameter vector (float64, see :func:`pack`)::

    p[0] E      Young's modulus [MPa]
    p[1] nu     Poisson's ratio [-]
    p[2] rho    density [t/mm^3]
    p[3] lambda Lame's first parameter [MPa]
    p[4] G      shear modulus [MPa]

Every material of :mod:`bonesph.sph.materials` starts its vector with these five
entries, so a solver can read E, nu, rho, lambda and G without knowing the material.

Nothing is compiled and numba is not imported until :func:`compiled_point` or
:func:`update_range` is first called.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.materials.loops import MaterialLoops
from bonesph.sph.retarget import device_function

__all__ = [
    "ElasticParams",
    "N_STATE",
    "N_BASE",
    "P_E",
    "P_NU",
    "P_RHO",
    "P_LAMBDA",
    "P_SHEAR",
    "pack",
    "stress_update_point",
    "compiled_point",
    "update_range",
    "stress_update_reference",
    "jaumann_elastic_trial",
    "check_elastic_constants",
]

#: Internal variables per particle. Elasticity has none; one unused slot keeps every
#: material's state array two-dimensional, shape (n, N_STATE).
N_STATE = 1

#: Length of the packed vector's common prefix [E, nu, rho, lambda, G].
N_BASE = 5
#: Offsets of the packed parameters every material layout starts with (module docstring).
P_E, P_NU, P_RHO, P_LAMBDA, P_SHEAR = 0, 1, 2, 3, 4


def check_elastic_constants(youngs_modulus_mpa: float, poisson_ratio: float,
                            density_t_per_mm3: float, owner: str) -> None:
    """Raise :class:`InputError` unless E > 0, -1 < nu < 0.5 and rho > 0 (all finite).

    Args:
        youngs_modulus_mpa: Young's modulus E [MPa].
        poisson_ratio: Poisson's ratio nu [-].
        density_t_per_mm3: density rho [t/mm^3] (1.9 g/cm^3 = 1.9e-9 t/mm^3).
        owner: name of the parameter class, used in the message.
    """
    e, nu, rho = youngs_modulus_mpa, poisson_ratio, density_t_per_mm3
    if not (math.isfinite(e) and e > 0):
        raise InputError(f"{owner}: youngs_modulus_mpa = {e!r} is not a positive number",
                         "give Young's modulus in MPa, e.g. youngs_modulus_mpa=300")
    if not (math.isfinite(nu) and -1.0 < nu < 0.5):
        raise InputError(f"{owner}: poisson_ratio = {nu!r} is outside (-1, 0.5)",
                         "give a Poisson's ratio strictly between -1 and 0.5 (0.5 is "
                         "incompressible, which an explicit solver cannot take), e.g. 0.3")
    if not (math.isfinite(rho) and rho > 0):
        raise InputError(f"{owner}: density_t_per_mm3 = {rho!r} is not a positive number",
                         "give the density in t/mm^3: 1.9 g/cm^3 is 1.9e-9 t/mm^3")
    if rho > 1e-6:
        raise InputError(f"{owner}: density_t_per_mm3 = {rho!r} is over 1000 g/cm^3",
                         "the unit is t/mm^3: 1.9 g/cm^3 is 1.9e-9 (was it given in kg/m^3 "
                         "or g/cm^3?)")


class _IsotropicMixin:
    """Derived moduli of an isotropic material with fields E, nu and rho."""

    youngs_modulus_mpa: float
    poisson_ratio: float
    density_t_per_mm3: float

    @property
    def bulk_modulus(self) -> float:
        """K = E / (3 (1 - 2 nu)) [MPa]."""
        return self.youngs_modulus_mpa / (3.0 * (1.0 - 2.0 * self.poisson_ratio))

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [MPa]."""
        return self.youngs_modulus_mpa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lame_lambda(self) -> float:
        """lambda = K - 2 G / 3 = E nu / ((1 + nu)(1 - 2 nu)) [MPa]."""
        nu = self.poisson_ratio
        return self.youngs_modulus_mpa * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    @property
    def p_wave_modulus(self) -> float:
        """M = K + 4 G / 3 = lambda + 2 G, the uniaxial-strain (constrained) modulus [MPa]."""
        return self.bulk_modulus + 4.0 * self.shear_modulus / 3.0

    @property
    def wave_speed(self) -> float:
        """Longitudinal (dilatational) wave speed c = sqrt(M / rho) [mm/s]."""
        return math.sqrt(self.p_wave_modulus / self.density_t_per_mm3)


@dataclass(frozen=True, kw_only=True)
class ElasticParams(_IsotropicMixin):
    """Linear isotropic elastic material.

    Args:
        youngs_modulus_mpa: Young's modulus E [MPa].
        poisson_ratio: Poisson's ratio nu, -1 < nu < 0.5 [-].
        density_t_per_mm3: density rho [t/mm^3] (1.9 g/cm^3 = 1.9e-9 t/mm^3).

    Raises:
        InputError: for a non-positive modulus or density, or nu outside (-1, 0.5).
    """

    youngs_modulus_mpa: float
    poisson_ratio: float
    density_t_per_mm3: float

    def __post_init__(self) -> None:
        check_elastic_constants(self.youngs_modulus_mpa, self.poisson_ratio,
                                self.density_t_per_mm3, type(self).__name__)


def pack(params: ElasticParams) -> np.ndarray:
    """The float64 parameter vector [E, nu, rho, lambda, G] read by the compiled update.

    Args:
        params: the material.

    Returns:
        shape (N_BASE,) = (5,), float64. Cast it (``p.astype(np.float32)``) for a
        float32 run.
    """
    return np.array([params.youngs_modulus_mpa, params.poisson_ratio, params.density_t_per_mm3,
                     params.lame_lambda, params.shear_modulus], dtype=np.float64)


@device_function
def jaumann_trial(sig, D, Wsp, dt, lam, g2):
    """The elastic trial stress of one explicit hypoelastic step at one particle,

        sigma_tr = sigma + dt (W sigma - sigma W) + lambda tr(D dt) I + 2 G D dt,

    as its six independent components (s00, s11, s22, s01, s02, s12) [MPa]; ``sig`` is
    read as symmetric (upper triangle), ``D`` and ``Wsp`` symmetrised and
    skew-symmetrised on the fly; ``lam`` = lambda, ``g2`` = 2 G [MPa]. Shared by every
    material's point function (a registered device function)."""
    s00 = sig[0, 0]
    s11 = sig[1, 1]
    s22 = sig[2, 2]
    s01 = sig[0, 1]
    s02 = sig[0, 2]
    s12 = sig[1, 2]
    a = 0.5 * (Wsp[0, 1] - Wsp[1, 0])
    b = 0.5 * (Wsp[0, 2] - Wsp[2, 0])
    c = 0.5 * (Wsp[1, 2] - Wsp[2, 1])
    # W sig - sig W for symmetric sig and W = [[0, a, b], [-a, 0, c], [-b, -c, 0]].
    r00 = 2.0 * (a * s01 + b * s02)
    r11 = 2.0 * (c * s12 - a * s01)
    r22 = -2.0 * (b * s02 + c * s12)
    r01 = a * (s11 - s00) + b * s12 + c * s02
    r02 = b * (s22 - s00) + a * s12 - c * s01
    r12 = c * (s22 - s11) - a * s02 - b * s01
    e00 = D[0, 0] * dt
    e11 = D[1, 1] * dt
    e22 = D[2, 2] * dt
    e01 = 0.5 * (D[0, 1] + D[1, 0]) * dt
    e02 = 0.5 * (D[0, 2] + D[2, 0]) * dt
    e12 = 0.5 * (D[1, 2] + D[2, 1]) * dt
    ltr = lam * (e00 + e11 + e22)
    s00 = s00 + dt * r00 + ltr + g2 * e00
    s11 = s11 + dt * r11 + ltr + g2 * e11
    s22 = s22 + dt * r22 + ltr + g2 * e22
    s01 = s01 + dt * r01 + g2 * e01
    s02 = s02 + dt * r02 + g2 * e02
    s12 = s12 + dt * r12 + g2 * e12
    return s00, s11, s22, s01, s02, s12


@device_function
def store_stress(sig, s00, s11, s22, s01, s02, s12):
    """Write the six independent components into the symmetric (3, 3) ``sig``."""
    sig[0, 0] = s00
    sig[1, 1] = s11
    sig[2, 2] = s22
    sig[0, 1] = s01
    sig[1, 0] = s01
    sig[0, 2] = s02
    sig[2, 0] = s02
    sig[1, 2] = s12
    sig[2, 1] = s12


@device_function
def von_mises_split(s00, s11, s22, s01, s02, s12):
    """The mean stress, the deviator's diagonal (d00, d11, d22; its off-diagonal is the
    stress's) and the von Mises equivalent stress q = sqrt(3 J2) of a stress."""
    mean = (s00 + s11 + s22) / 3.0
    d00 = s00 - mean
    d11 = s11 - mean
    d22 = s22 - mean
    q = math.sqrt(3.0 * (0.5 * (d00 * d00 + d11 * d11 + d22 * d22)
                         + s01 * s01 + s02 * s02 + s12 * s12))
    return mean, d00, d11, d22, q


@device_function
def scaled_deviator(mean, f, d00, d11, d22, s01, s02, s12):
    """The stress mean I + f dev (dev = (d00, d11, d22, s01, s02, s12)) as its six
    components: a return along the deviator (von Mises) or with the mean returned apart."""
    return mean + f * d00, mean + f * d11, mean + f * d22, f * s01, f * s02, f * s12


def stress_update_point(sig, D, Wsp, dt, state, p):
    """One explicit hypoelastic step at one particle, in place.

        sigma <- sigma + dt (W sigma - sigma W)                 (Jaumann rotation)
        sigma <- sigma + lambda tr(D dt) I + 2 G D dt            (Hooke increment)

    Written for numba: the same function compiles with ``numba.njit`` and as a CUDA
    device function (``numba.cuda.jit(device=True)``); it allocates nothing and raises
    nothing. ``sig`` is read as symmetric (upper triangle); ``D`` and ``Wsp`` are
    symmetrised and skew-symmetrised on the fly. With float32 arrays the arithmetic runs
    in float64 wherever a Python literal (0.5) or a float64 ``dt`` meets it; pass
    ``np.float32(dt)`` and a float32 ``p`` to keep most of it in float32.

    Args:
        sig: Cauchy stress at the start of the step, overwritten with the end-of-step
            stress [MPa], shape (3, 3), tension positive.
        D: rate of deformation sym(L) [1/s], shape (3, 3).
        Wsp: spin skew(L) [1/s], shape (3, 3).
        dt: time step [s].
        state: internal variables, shape (N_STATE,) (unused).
        p: packed parameters, see :func:`pack`.

    Returns:
        The plastic dissipation of the step per unit volume [MPa = mJ/mm^3]: always 0.
    """
    lam = p[P_LAMBDA]
    g2 = p[P_SHEAR] + p[P_SHEAR]
    s00, s11, s22, s01, s02, s12 = jaumann_trial(sig, D, Wsp, dt, lam, g2)
    store_stress(sig, s00, s11, s22, s01, s02, s12)
    return 0.0


# --- compiled versions, built on first use (bonesph.sph.materials.loops) -----------

_LOOPS = MaterialLoops(stress_update_point, N_STATE, "elastic")
#: ``numba.njit(inline='never', cache=True)(stress_update_point)``, built once.
compiled_point = _LOOPS.compiled_point
#: Apply :func:`stress_update_point` to the particles ``idx`` in place (parallel numba
#: loop; serial for small index sets). Returns the sum of ``diss[idx]`` [MPa].
update_range = _LOOPS.update_range


# --- NumPy reference ----------------------------------------------------------------

def jaumann_elastic_trial(sig, D, Wsp, dt, lame_lambda, shear_modulus) -> np.ndarray:
    """Rotated stress plus the elastic increment, for n particles at once (NumPy).

        sigma_tr = sigma + dt (W sigma - sigma W) + lambda tr(D dt) I + 2 G D dt

    with D and W first made exactly symmetric and skew.

    Args:
        sig: stresses [MPa], shape (n, 3, 3).
        D: rates of deformation [1/s], shape (n, 3, 3).
        Wsp: spins [1/s], shape (n, 3, 3).
        dt: time step [s].
        lame_lambda: lambda [MPa].
        shear_modulus: G [MPa].

    Returns:
        The trial stress [MPa], float64 shape (n, 3, 3) (a new array).
    """
    sig = np.asarray(sig, dtype=np.float64)
    D = np.asarray(D, dtype=np.float64)
    W = np.asarray(Wsp, dtype=np.float64)
    D = 0.5 * (D + np.swapaxes(D, -1, -2))
    W = 0.5 * (W - np.swapaxes(W, -1, -2))
    dt = float(dt)
    rot = sig + dt * (W @ sig - sig @ W)
    deps = D * dt
    tr = np.einsum("nii->n", deps)
    return rot + lame_lambda * tr[:, None, None] * np.eye(3) + 2.0 * shear_modulus * deps


def stress_update_reference(sig, D, Wsp, dt, state, params: ElasticParams):
    """Plain NumPy version of :func:`stress_update_point` for n particles (the test oracle).

    Args:
        sig: stresses at the start of the step [MPa], shape (n, 3, 3) (not modified).
        D: rates of deformation [1/s], shape (n, 3, 3).
        Wsp: spins [1/s], shape (n, 3, 3).
        dt: time step [s].
        state: internal variables, shape (n, N_STATE) (copied unchanged).
        params: the material.

    Returns:
        (sig_new (n, 3, 3) [MPa], state_new (n, N_STATE), diss (n,) [MPa] = zeros).
    """
    new = jaumann_elastic_trial(sig, D, Wsp, dt, params.lame_lambda, params.shear_modulus)
    state_new = np.array(state, dtype=np.float64, copy=True)
    return new, state_new, np.zeros(new.shape[0])
