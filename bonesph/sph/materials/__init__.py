"""Material models of the SPH solid solver, one module per material.

Each module provides the same interface, so the solver treats materials alike and calls
each one's compiled loop on that material's own particles (never one kernel with a chain
of ``if material == ...``):

- a frozen, keyword-only parameter dataclass, validated on construction
  (:class:`~bonesph.errors.InputError`), with ``bulk_modulus``, ``shear_modulus``,
  ``lame_lambda``, ``p_wave_modulus`` (K + 4 G / 3) [MPa] and ``wave_speed``
  (sqrt(M / rho)) [mm/s];
- ``N_STATE``: internal variables per particle (state arrays are (n, N_STATE));
- ``pack(params)``: the float64 parameter vector of the compiled code; every layout
  starts with [E, nu, rho, lambda, G];
- ``stress_update_point(sig, D, Wsp, dt, state, p) -> dissipation``: the physics at one
  particle, in place, compilable by ``numba.njit`` and as a CUDA device function;
- ``compiled_point()`` and ``update_range(sig, D, Wsp, dt, state, p, idx, diss, scale=None, strain=None)``: the
  numba versions, built (and cached on disk) on first use;
- ``stress_update_reference(sig, D, Wsp, dt, state, params)``: a vectorised NumPy
  oracle.

Modules: :mod:`.elastic` (linear isotropic), :mod:`.softened_von_mises` (the study's
bone), :mod:`.crushable_bone` (the same tissue in partial-volume particles that crush
and densify), :mod:`.resin` (the epoxy-putty jacket). A module may also give
``initial_state(state, idx, bone_fraction)`` (its state from the particles' bone
fractions) and ``max_stiffening(params, bone_fraction)`` (how much stiffer a particle can
get, for the stable step). Importing them loads neither numba nor
any compiled code.

Units: mm, N, MPa, s, t (density in t/mm^3); stress tension-positive.
"""

from __future__ import annotations

from bonesph.sph.materials import crushable_bone, elastic, resin, softened_von_mises

__all__ = ["elastic", "softened_von_mises", "crushable_bone", "resin"]
