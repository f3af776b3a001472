"""Small building blocks shared by the verification cases: lattices, models, drivers."""

from __future__ import annotations

import numpy as np

from bonesph.sph.model import Loading, build_model
from bonesph.sph.settings import SolverSettings

__all__ = ["lattice", "single_material_model", "quasi_static_settings", "case_settings", "OVERRIDES"]

#: Settings forced onto every case (benchmarks/stabilisation.py uses it to measure what
#: each stabilisation parameter does to the verification cases). Empty by default.
OVERRIDES: dict = {}


def lattice(nx: int, ny: int, nz: int, dx: float, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Cell-centred cubic lattice, (nx ny nz, 3) positions [mm] from ``origin``."""
    g = [(np.arange(k) + 0.5) * dx + o for k, o in zip((nx, ny, nz), origin)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


def single_material_model(x: np.ndarray, dx: float, module, params, *, settings: SolverSettings,
                          loading: Loading = Loading()):
    """A model of one material over all particles."""
    return build_model(x, spacing_mm=dx, materials=[("solid", module, params, np.arange(len(x)))],
                       settings=settings, loading=loading)


def case_settings(**kw) -> SolverSettings:
    """A case's settings, with :data:`OVERRIDES` applied on top."""
    kw.update(OVERRIDES)
    return SolverSettings(**kw)


def quasi_static_settings(**kw) -> SolverSettings:
    """Settings for slow loading: viscosity on, kernel correction on (thin specimens)."""
    base = dict(kernel_correction=True, av_alpha=1.0, artificial_stress_eps=0.0)
    base.update(kw)
    return case_settings(**base)
