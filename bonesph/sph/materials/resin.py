"""The epoxy-putty jacket: linear elastic, optionally von Mises perfectly plastic.

The reference study (Kulper et al. 2017) wrapped each bone block in a 2.5 mm layer of
hand-mixed epoxy putty but gives no properties for it. The defaults below are an
*assumption*, not a measured or datasheet value:

- E = 2000 MPa. Cured structural epoxies have E of roughly 2.5-3.5 GPa; a hand-kneaded
  putty entrains air and is not cured under controlled conditions, so a value at the low
  end of that range is taken. It is still about 7 times the bone particles' E (300 MPa),
  so the jacket confines the block as a stiff, but not rigid, wall.
- nu = 0.35, typical of glassy epoxies (about 0.33-0.40).
- rho = 1.7e-9 t/mm^3 (1.7 g/cm^3): unfilled epoxy is about 1.1-1.3 g/cm^3, putties are
  mineral-filled and denser. Only the explicit time step and inertia depend on it.
- No yield by default (``yield_stress_mpa=None``): epoxies yield in compression at tens
  of MPa, far above what a jacket around bone that flows at 5 MPa carries. Give a
  ``yield_stress_mpa`` to make it von Mises perfectly plastic.

Every value is a parameter of :class:`ResinParams`.

The update is the one of :mod:`bonesph.sph.materials.softened_von_mises` (Jaumann
rotation, elastic trial, radial return) with a one-point table: sigma_u(k) = f_y, or
+inf for the purely elastic resin, so that one compiled function serves both. Packed
vector: ``[E, nu, rho, lambda, G, 1, 0, f_y or inf]``; state ``[k]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bonesph.errors import InputError
from bonesph.sph.materials import elastic as _elastic
from bonesph.sph.materials import softened_von_mises as _svm
from bonesph.sph.materials.elastic import _IsotropicMixin, check_elastic_constants

__all__ = [
    "ResinParams",
    "N_STATE",
    "pack",
    "stress_update_point",
    "compiled_point",
    "update_range",
    "stress_update_reference",
]

#: Internal variables per particle: [k], as for softened von Mises (0 while elastic).
N_STATE = _svm.N_STATE

#: The point update, shared with softened von Mises (see the module docstring).
stress_update_point = _svm.stress_update_point
compiled_point = _svm.compiled_point
update_range = _svm.update_range

_OWNER = "ResinParams"


@dataclass(frozen=True, kw_only=True)
class ResinParams(_IsotropicMixin):
    """Epoxy putty: isotropic elastic, with an optional von Mises yield stress.

    Args:
        youngs_modulus_mpa: E [MPa] (*assumption* 2000, see the module docstring).
        poisson_ratio: nu [-] (*assumption* 0.35).
        density_t_per_mm3: rho [t/mm^3] (*assumption* 1.7e-9, i.e. 1.7 g/cm^3).
        yield_stress_mpa: uniaxial yield stress of a perfectly plastic resin [MPa], or
            None for a purely elastic one (default).

    Raises:
        InputError: for a non-positive modulus, density or yield stress, or nu outside
            (-1, 0.5).
    """

    youngs_modulus_mpa: float = 2000.0
    poisson_ratio: float = 0.35
    density_t_per_mm3: float = 1.7e-9
    yield_stress_mpa: float | None = None

    def __post_init__(self) -> None:
        check_elastic_constants(self.youngs_modulus_mpa, self.poisson_ratio,
                                self.density_t_per_mm3, _OWNER)
        fy = self.yield_stress_mpa
        if fy is not None and not (math.isfinite(fy) and fy > 0):
            raise InputError(f"{_OWNER}: yield_stress_mpa = {fy!r} is not a positive number",
                             "give the resin's yield stress in MPa, or None for an elastic "
                             "resin")


def pack(params: ResinParams) -> np.ndarray:
    """The float64 vector [E, nu, rho, lambda, G, 1, 0, f_y] (f_y = inf when elastic).

    Args:
        params: the resin.

    Returns:
        shape (8,), float64; the layout of :func:`softened_von_mises.pack` with a
        one-point table.
    """
    fy = math.inf if params.yield_stress_mpa is None else params.yield_stress_mpa
    return np.concatenate([_elastic.pack(_elastic_part(params)), [1.0, 0.0, fy]])


def _elastic_part(params: ResinParams) -> _elastic.ElasticParams:
    return _elastic.ElasticParams(youngs_modulus_mpa=params.youngs_modulus_mpa,
                                  poisson_ratio=params.poisson_ratio,
                                  density_t_per_mm3=params.density_t_per_mm3)


def stress_update_reference(sig, D, Wsp, dt, state, params: ResinParams):
    """Plain NumPy update of n resin particles (the test oracle).

    Elastic resin: :func:`bonesph.sph.materials.elastic.stress_update_reference`
    (state copied unchanged); with a yield stress: the softened von Mises reference with
    a constant flow stress.

    Args:
        sig: stresses at the start of the step [MPa], shape (n, 3, 3).
        D: rates of deformation [1/s], shape (n, 3, 3).
        Wsp: spins [1/s], shape (n, 3, 3).
        dt: time step [s].
        state: internal variables, shape (n, N_STATE).
        params: the resin.

    Returns:
        (sig_new (n, 3, 3) [MPa], state_new (n, N_STATE), diss (n,) [MPa]).
    """
    if params.yield_stress_mpa is None:
        return _elastic.stress_update_reference(sig, D, Wsp, dt, state, _elastic_part(params))
    plastic = _svm.SoftenedVonMisesParams.perfectly_plastic(
        yield_stress_mpa=params.yield_stress_mpa, youngs_modulus_mpa=params.youngs_modulus_mpa,
        poisson_ratio=params.poisson_ratio, density_t_per_mm3=params.density_t_per_mm3)
    return _svm.stress_update_reference(sig, D, Wsp, dt, state, plastic)
