"""The solver's checks and bookkeeping, shared by every device: the stable time step, the
energy of the kick, the checks that stop a bad run, and the energy balance.

The step itself is :func:`bonesph.sph.step.advance` (driven by a
:class:`~bonesph.sph.step.Stepper` from :func:`~bonesph.sph.step.make_stepper`).
"""

from __future__ import annotations

import math

import numpy as np

from bonesph.errors import SolverError
from bonesph.sph.model import Model, State

__all__ = ["SolverError", "stable_time_step", "stable_step_for", "book_kick", "check_state", "energy_balance"]


#: the contact spring's step over cfl x sqrt(m/k): leapfrog's limit for a spring alone,
#: dt < 2 sqrt(m/k) (was 1, a fifth of it: on the c1 punch block that limited the step
#: to 0.68 of the wave-speed step, benchmarks/peer_c1.py)
SPRING_STEP_FACTOR = 2.0


def stable_time_step(model: Model, state: State) -> float:
    """dt = cfl h / (c_max + |v|_max), also below the contact spring's limit [s].

    The penalty spring k on the lightest particle m alone is stable under leapfrog for
    dt < 2 sqrt(m/k); the step is kept below cfl x that, the same share of its limit as
    the wave-speed step keeps of the material's (measured: an elastic lattice goes
    unstable at cfl 1.0; benchmarks/stable_step.py). Both limits taken at once, the
    frequencies add in squares (omega^2 <= omega_material^2 + k/m), so the smaller of
    the two steps is within sqrt(2) of the combined bound: at the default cfl 0.4 a step
    is 0.57 of the critical one at worst.
    """
    from bonesph.sph.backends import cpu_loops

    vmax = math.sqrt(cpu_loops.max_sq_speed(state.v)) if model.n else 0.0
    return stable_step_for(model, vmax)


def stable_step_for(model: Model, vmax: float) -> float:
    """The stable step of :func:`stable_time_step` for a largest particle speed vmax
    [mm/s] (shared by the CPU and GPU paths)."""
    s = model.settings
    dt = s.cfl * model.h / (model.c_max + vmax)
    k = model.loading.contact_stiffness_n_per_mm
    if model.loading.indenter is not None and k > 0:
        dt = min(dt, SPRING_STEP_FACTOR * s.cfl * math.sqrt(model.m_min / k))
    return dt


def book_kick(model: Model, state: State, parts, dt: float, prescribed_force) -> None:
    """Book the kick's energy parts (sums of kick_body's e_parts rows) in the ledger and
    the force holding the prescribed velocities (shared by the CPU and GPU paths).

    Args:
        parts: the six sums (contact work rate, damping dissipation rate, kinetic
            energy, indenter work rate, prescribed work rate, wall friction dissipation
            rate).
        prescribed_force: callable returning the (n, 3) per-particle holding forces
            (only called when there are prescribed particles).
    """
    lo = model.loading
    e = state.energy
    if lo.indenter is not None:
        e["contact_work"] += float(parts[0]) * dt
        # the indenter's work on the particles: (sum of contact forces) . v_indenter
        e["external_work"] += float(parts[3]) * dt
        e["indenter_work"] += float(parts[3]) * dt
    e["damping_dissipation"] += float(parts[1]) * dt
    e["wall_friction_dissipation"] += float(parts[5]) * dt
    e["kinetic"] = float(parts[2])
    if lo.prescribed.size:
        e["external_work"] += float(parts[4]) * dt
        state.prescribed_force_n = prescribed_force()[lo.prescribed].sum(axis=0)


def check_state(model: Model, state: State) -> None:
    """Stop on NaN or on particles outside the domain box.

    Raises:
        SolverError: naming the first bad particle.
    """
    bad = ~np.isfinite(state.x).all(axis=1) | ~np.isfinite(state.v).all(axis=1) \
        | ~np.isfinite(state.sig.reshape(model.n, 9)).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SolverError(f"NaN in particle {i} at step {state.step} (t = {state.t:.4e} s): "
                          f"{int(bad.sum())} particles affected; lower the CFL number or check the loading")
    out = (state.x < model.domain_lo).any(axis=1) | (state.x > model.domain_hi).any(axis=1)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise SolverError(f"particle {i} left the domain at step {state.step}: x = {state.x[i].tolist()} mm "
                          f"(domain {model.domain_lo.tolist()} .. {model.domain_hi.tolist()})")


def energy_balance(state: State) -> dict:
    """The ledger with the balance error.

    error = external_work - (kinetic + internal + viscous + damping + friction
            + wall friction + penalty) + artificial_stress_work, with penalty the
            contact reconciliation: the indenter's work minus the contact work on the
            particles and the friction is the energy stored in the penalty springs. The
            work of prescribed velocities (platens) is external work, not penalty energy.

    Returns:
        dict of ENERGY_TERMS plus 'penalty_energy', 'balance_error' and
        'balance_error_rel' (relative to the external work) [mJ].
    """
    e = dict(state.energy)
    penalty = e["indenter_work"] - e["contact_work"] - e["friction_dissipation"]
    stored = (e["kinetic"] + e["internal"] + e["viscous_dissipation"] + e["damping_dissipation"]
              + e["friction_dissipation"] + e["wall_friction_dissipation"] + penalty
              - e["artificial_stress_work"])
    err = e["external_work"] - stored
    e["penalty_energy"] = penalty
    e["elastic_energy"] = e["internal"] - e["plastic_dissipation"]
    e["balance_error"] = err
    ref = max(abs(e["external_work"]), abs(e["kinetic"]) + abs(e["internal"]), 1e-300)
    e["balance_error_rel"] = err / ref
    return e
