"""Case-file material tables -> the solver's material modules and parameter objects
(their constructors validate: a negative modulus, nu outside (-1, 0.5), ...)."""

from __future__ import annotations

import dataclasses

__all__ = ["bone_params", "resin_params", "crack_band_fracture_strain"]


def crack_band_fracture_strain(fracture_strain: float, residual_stress_mpa: float, youngs_modulus_mpa: float,
                               band_mm: float, spacing_mm: float) -> float:
    """The fracture strain of a particle of spacing h whose softening dissipates, per unit
    area of a one-particle band, what a band of width L = ``band_mm`` does with eps_f
    (the crack band of Bazant & Oh 1983, Mater Struct 16:155): the plastic strain over
    which the flow stress falls from f_y to f_r, k_f = eps_f - f_r / E, scales as L / h, so
    h x (f_y + f_r) / 2 x k_f is the same at every spacing.

        eps_f(h) = f_r / E + (eps_f - f_r / E) L / h
    """
    k_f = fracture_strain - residual_stress_mpa / youngs_modulus_mpa
    return residual_stress_mpa / youngs_modulus_mpa + k_f * band_mm / spacing_mm


def bone_params(section, spacing_mm: float | None = None):
    """The bone material module and its parameters from ``[materials.bone]``; with a
    ``crack_band_mm`` and the particle spacing, the fracture strain of that spacing
    (:func:`crack_band_fracture_strain`)."""
    from bonesph.errors import InputError
    from bonesph.sph.materials import elastic
    from bonesph.sph.materials import softened_von_mises as svm

    if section.model == "elastic":
        return elastic, elastic.ElasticParams(youngs_modulus_mpa=section.youngs_modulus_mpa,
                                              poisson_ratio=section.poisson_ratio,
                                              density_t_per_mm3=section.density_t_per_mm3)
    if section.model == "crushable_bone":
        from bonesph.sph.materials import crushable_bone as cb

        module, cls = cb, cb.CrushableBoneParams
        extra = {"plastic_poisson_ratio": section.plastic_poisson_ratio,
                 "densification_exponent": section.densification_exponent}
    else:
        module, cls, extra = svm, svm.SoftenedVonMisesParams, {}
    if section.curve is not None:
        strain = [p[0] for p in section.curve]
        stress = [p[1] for p in section.curve]
        params = cls.from_table(
            strain, stress, youngs_modulus_mpa=section.youngs_modulus_mpa, poisson_ratio=section.poisson_ratio,
            density_t_per_mm3=section.density_t_per_mm3)
        return module, dataclasses.replace(params, nonlocal_radius_mm=section.nonlocal_radius_mm, **extra)
    eps_f = section.fracture_strain
    band = section.crack_band_mm if spacing_mm is not None else None
    if band is not None:
        eps_f = crack_band_fracture_strain(eps_f, section.residual_stress_mpa, section.youngs_modulus_mpa,
                                           band, spacing_mm)
    try:
        return module, cls(
            youngs_modulus_mpa=section.youngs_modulus_mpa, poisson_ratio=section.poisson_ratio,
            density_t_per_mm3=section.density_t_per_mm3, yield_stress_mpa=section.yield_stress_mpa,
            fracture_strain=eps_f, residual_stress_mpa=section.residual_stress_mpa,
            nonlocal_radius_mm=section.nonlocal_radius_mm, **extra)
    except InputError as exc:
        if band is None:
            raise
        raise InputError(f"crack_band_mm = {band:g} at a particle spacing of {spacing_mm:g} mm gives a fracture "
                         f"strain of {eps_f:.4g}: {exc.problem}",
                         "give a crack_band_mm nearer the particle spacing, or none") from None


def resin_params(case, density_factor: float = 1.0):
    """The resin material module and its parameters (density x ``density_factor``)."""
    from bonesph.sph.materials import resin

    r = case.materials.resin
    return resin, resin.ResinParams(youngs_modulus_mpa=r.youngs_modulus_mpa, poisson_ratio=r.poisson_ratio,
                                    density_t_per_mm3=r.density_t_per_mm3 * density_factor,
                                    yield_stress_mpa=r.yield_stress_mpa)
