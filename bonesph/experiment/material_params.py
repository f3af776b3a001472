"""Case-file material tables -> the solver's material modules and parameter objects
(their constructors validate: a negative modulus, nu outside (-1, 0.5), ...)."""

from __future__ import annotations

__all__ = ["bone_params", "resin_params"]


def bone_params(section):
    """The bone material module and its parameters from ``[materials.bone]``."""
    from bonesph.sph.materials import elastic
    from bonesph.sph.materials import softened_von_mises as svm

    if section.model == "elastic":
        return elastic, elastic.ElasticParams(youngs_modulus_mpa=section.youngs_modulus_mpa,
                                              poisson_ratio=section.poisson_ratio,
                                              density_t_per_mm3=section.density_t_per_mm3)
    if section.curve is not None:
        strain = [p[0] for p in section.curve]
        stress = [p[1] for p in section.curve]
        return svm, svm.SoftenedVonMisesParams.from_table(
            strain, stress, youngs_modulus_mpa=section.youngs_modulus_mpa, poisson_ratio=section.poisson_ratio,
            density_t_per_mm3=section.density_t_per_mm3)
    return svm, svm.SoftenedVonMisesParams(
        youngs_modulus_mpa=section.youngs_modulus_mpa, poisson_ratio=section.poisson_ratio,
        density_t_per_mm3=section.density_t_per_mm3, yield_stress_mpa=section.yield_stress_mpa,
        fracture_strain=section.fracture_strain, residual_stress_mpa=section.residual_stress_mpa)


def resin_params(case, density_factor: float = 1.0):
    """The resin material module and its parameters (density x ``density_factor``)."""
    from bonesph.sph.materials import resin

    r = case.materials.resin
    return resin, resin.ResinParams(youngs_modulus_mpa=r.youngs_modulus_mpa, poisson_ratio=r.poisson_ratio,
                                    density_t_per_mm3=r.density_t_per_mm3 * density_factor,
                                    yield_stress_mpa=r.yield_stress_mpa)
